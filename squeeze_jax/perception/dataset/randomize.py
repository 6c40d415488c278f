"""Domain randomisation of the scene: the DR model (``build_dr_model``: a background wall
and distractor shapes added to the MJCF) and ``Randomizer``, which draws a frame's look
(light, colours, wall, distractors) into the model from the frame's generator.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from squeeze_jax.core.checks import check_int_in
from squeeze_jax.robot.scene import default_scene_path

__all__ = ["Randomizer", "build_dr_model"]

_D = np.pi / 180.0
_HIDDEN_POS = (0.0, -50.0, 0.0)  # behind the camera (at y = -1, looking along +y)


def build_dr_model(path=None, n_distractors: int = 6) -> mujoco.MjModel:
    """The scene's MjModel with a background wall and ``n_distractors`` distractor shapes.

    The extra geoms are world geoms named ``dr_wall`` and ``dr_distractor_<k>`` (box,
    sphere, cylinder, capsule in turn), group 0, colliding with nothing, parked behind the
    camera (invisible) until ``Randomizer`` places them. The joints, ``qpos`` layout and
    the model statistics (hence the renderer's near / far planes) are the scene's, so the
    nominal look renders exactly as ``scene.mj_model`` does.

    Args:
      path: the MJCF (default ``squeeze_jax.robot.scene.default_scene_path()``).
      n_distractors: number of distractor geoms.
    """
    n_distractors = check_int_in("n_distractors", n_distractors, 0, 64)
    path = Path(path) if path is not None else default_scene_path()
    if not path.exists():
        raise ValueError(f"path: no MJCF at {path}")
    base = mujoco.MjModel.from_xml_path(str(path))
    spec = mujoco.MjSpec.from_file(str(path))
    world = spec.worldbody
    box = mujoco.mjtGeom.mjGEOM_BOX
    common = dict(contype=0, conaffinity=0, group=0, pos=list(_HIDDEN_POS))
    world.add_geom(
        name="dr_wall", type=box, size=[3.0, 0.01, 2.0], rgba=[0.5, 0.5, 0.5, 1], **common
    )
    types = (
        box,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
    )
    for k in range(n_distractors):
        world.add_geom(
            name=f"dr_distractor_{k}",
            type=types[k % 4],
            size=[0.03, 0.03, 0.03],
            rgba=[0.5, 0.5, 0.5, 1],
            **common,
        )
    spec.stat.extent = base.stat.extent
    spec.stat.center = base.stat.center
    spec.stat.meansize = base.stat.meansize
    m = spec.compile()
    if m.nq != base.nq or m.njnt != base.njnt or m.nbody != base.nbody:
        raise RuntimeError("build_dr_model: the DR geoms changed the scene's joints or bodies")
    return m


def _rand_rotation_quat(rng) -> np.ndarray:
    q = rng.standard_normal(4)
    return q / np.linalg.norm(q)


def _yaw_quat(a) -> np.ndarray:
    return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


class Randomizer:
    """Sets the DR fields of a renderer's model (``Renderer(..., mj_model=build_dr_model())
    .model``) per frame: ``nominal()`` restores the scene's look, ``randomize(rng, uv, z)``
    draws a random one (every randomised field is written on every call).

    Args:
      model: the MjModel that is drawn (mutated in place).
      K: (3, 3) camera intrinsics (``scene.K``); the camera pose is read from ``model``.
      image_size: (W, H).
    """

    def __init__(self, model: mujoco.MjModel, K, image_size=(640, 480)):
        if not isinstance(model, mujoco.MjModel):
            raise ValueError(f"model: a mujoco.MjModel, got {type(model)}")
        m = self.model = model
        self.K = np.asarray(K, np.float64)
        self.image_size = tuple(int(v) for v in image_size)

        def gid(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.wall = gid("dr_wall")
        if self.wall < 0:
            raise ValueError("model: no 'dr_wall' geom; build it with build_dr_model()")
        self.distractors = []
        while (g := gid(f"dr_distractor_{len(self.distractors)}")) >= 0:
            self.distractors.append(g)
        self.table = gid("table")
        self.table_mat = int(m.geom_matid[self.table]) if self.table >= 0 else -1
        dr = {self.wall, *self.distractors}
        self.arm = [
            g
            for g in range(m.ngeom)
            if m.geom_group[g] == 0 and m.geom_bodyid[g] != 0 and g not in dr
        ]
        self.gripper = [g for g in range(m.ngeom) if m.geom_group[g] == 1]
        self._nom = {
            f: getattr(m, f).copy()
            for f in (
                "geom_rgba",
                "geom_pos",
                "geom_quat",
                "geom_size",
                "mat_rgba",
                "light_pos",
                "light_dir",
                "light_diffuse",
                "light_ambient",
                "light_specular",
            )
        }
        hl = m.vis.headlight
        self._nom_head = (hl.ambient.copy(), hl.diffuse.copy(), hl.specular.copy())
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "realsense")
        T = np.eye(4)
        T[:3, :3] = d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = d.cam_xpos[cam]
        self.T_W_C = T  # OpenCV camera frame C in the MuJoCo world W

    def nominal(self) -> None:
        """Write the scene's nominal look (DR geoms parked behind the camera)."""
        m = self.model
        for f, v in self._nom.items():
            getattr(m, f)[:] = v
        hl = m.vis.headlight
        hl.ambient[:], hl.diffuse[:], hl.specular[:] = self._nom_head

    def randomize(self, rng: np.random.Generator, uv=None, z=None, *, p_occlude=0.15) -> None:
        """Draw a random look from ``rng``.

        Args:
          rng: the frame's generator.
          uv, z: (9, 2) pixels and (9,) depths of the gripper keypoints; a distractor whose
            disc overlaps the gripper's and lies in front of it is kept with probability
            ``p_occlude``, else redrawn (so most frames show the whole gripper).
        """
        m = self.model
        self.nominal()
        # Light: direction from above, aimed at the workspace.
        for i in range(m.nlight):
            az, el = rng.uniform(0, 2 * np.pi), rng.uniform(20 * _D, 90 * _D)
            d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
            m.light_dir[i] = d
            m.light_pos[i] = np.array([0.3, 0.0, 0.2]) - rng.uniform(1.0, 2.5) * d
            m.light_diffuse[i] = rng.uniform(0.2, 1.2) * (1 + rng.uniform(-0.15, 0.15, 3))
            m.light_ambient[i] = rng.uniform(0.0, 0.3)
            m.light_specular[i] = rng.uniform(0.0, 0.5)
        hl = m.vis.headlight
        hl.ambient[:] = rng.uniform(0.0, 0.25)
        hl.diffuse[:] = rng.uniform(0.1, 0.6)
        hl.specular[:] = rng.uniform(0.0, 0.3)
        # Table: geom colour and material tint (the checker texture multiplies them).
        if self.table >= 0:
            m.geom_rgba[self.table, :3] = rng.uniform(0.05, 1.0, 3)
            if self.table_mat >= 0:
                m.mat_rgba[self.table_mat, :3] = rng.uniform(0.4, 1.0, 3)
        # Wall behind the robot, or the nominal black background.
        if rng.random() < 0.7:
            m.geom_pos[self.wall] = (rng.uniform(-0.2, 0.8), rng.uniform(0.6, 1.2), 0.0)
            m.geom_quat[self.wall] = _yaw_quat(rng.uniform(-25 * _D, 25 * _D))
            m.geom_rgba[self.wall, :3] = rng.uniform(0.0, 1.0, 3)
        # Arm links: one colour, each link perturbed.
        base = rng.uniform(0.0, 1.0, 3)
        for g in self.arm:
            m.geom_rgba[g, :3] = np.clip(base + rng.normal(0.0, 0.08, 3), 0.0, 1.0)
        # Gripper: moderate grey levels and tints around its nominal dark grey.
        scale, tint = rng.uniform(0.6, 1.8), rng.normal(0.0, 0.03, 3)
        for g in self.gripper:
            rgb = self._nom["geom_rgba"][g, :3] * scale + tint + rng.normal(0.0, 0.02, 3)
            m.geom_rgba[g, :3] = np.clip(rgb, 0.0, 1.0)
        # Distractors.
        for g in self.distractors:
            self._place_distractor(g, rng, uv, z, p_occlude)

    def _place_distractor(self, g, rng, uv, z, p_occlude) -> None:
        m = self.model
        visible = rng.random() < 0.6
        t = m.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            size = rng.uniform(0.015, 0.08, 3)
            rbound = float(np.linalg.norm(size))
        elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
            size = np.array([rng.uniform(0.015, 0.08), 0.0, 0.0])
            rbound = float(size[0])
        else:  # cylinder, capsule: radius, half-length
            size = np.array([rng.uniform(0.01, 0.05), rng.uniform(0.02, 0.1), 0.0])
            rbound = float(
                np.hypot(size[0], size[1])
                if t == mujoco.mjtGeom.mjGEOM_CYLINDER
                else size[0] + size[1]
            )
        quat = _rand_rotation_quat(rng)
        rgb = rng.uniform(0.0, 1.0, 3)
        W, H = self.image_size
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        if uv is not None and z is not None:
            uv_g = np.asarray(uv, float)[-1]
            r_g = float(np.max(np.linalg.norm(np.asarray(uv, float) - uv_g, axis=-1)))
            z_g = float(np.min(z))
        pos = None
        for _ in range(20):
            u, v = rng.uniform(-40, W + 40), rng.uniform(-40, H + 40)
            d = rng.uniform(0.3, 1.9)
            if uv is not None and z is not None:
                overlap = np.hypot(u - uv_g[0], v - uv_g[1]) < r_g + fx * rbound / d
                if overlap and d - rbound < z_g and rng.random() >= p_occlude:
                    continue
            p_C = np.array([(u - cx) * d / fx, (v - cy) * d / fy, d, 1.0])
            pos = (self.T_W_C @ p_C)[:3]
            pos[2] = max(pos[2], 0.5 * rbound)  # not (much) below the table
            break
        if visible and pos is not None:
            m.geom_size[g] = size
            m.geom_quat[g] = quat
            m.geom_pos[g] = pos
            m.geom_rgba[g, :3] = rgb
