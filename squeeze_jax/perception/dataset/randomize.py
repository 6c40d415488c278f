"""Domain randomisation of the scene: the DR model (``build_dr_model``: a background wall,
distractor shapes and, optionally, occluders held by the gripper added to the MJCF) and
``Randomizer``, which draws a frame's look (light, colours, wall, distractors) and its
occluders (the target plate, a held plate, cylinder or box) into the model from the
frame's generator.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from squeeze_jax.core.checks import check_int_in
from squeeze_jax.robot.scene import default_scene_path

__all__ = ["Randomizer", "build_dr_model", "camera_T_W", "dr_frame"]

_D = np.pi / 180.0
_HIDDEN_POS = (0.0, -50.0, 0.0)  # behind the camera (at y = -1, looking along +y)
HELD = ("dr_held_plate", "dr_held_cylinder", "dr_held_box")  # build_dr_model(held=True)
_SHOWN, _HIDDEN_GROUP = 2, 3  # geom groups the renderer draws / hides (Renderer._opt)


def build_dr_model(
    path=None,
    n_distractors: int = 6,
    *,
    like=None,
    camera: str | None = None,
    held: bool = False,
) -> mujoco.MjModel:
    """The scene's MjModel with a background wall and ``n_distractors`` distractor shapes.

    The extra geoms are world geoms named ``dr_wall`` and ``dr_distractor_<k>`` (box,
    sphere, cylinder, capsule in turn), group 0, colliding with nothing, parked behind the
    camera (invisible) until ``Randomizer`` places them. The joints, ``qpos`` layout and
    the model statistics (hence the renderer's near / far planes) are the scene's, so the
    nominal look renders exactly as ``scene.mj_model`` does. With ``held``, three geoms
    ``HELD`` (a thin box, a cylinder, a box) are added to the gripper's body (the body of
    its first group-1 geom) in group 3, which the renderer hides, until
    ``Randomizer.occlude`` shows one.

    Args:
      path: the MJCF (default ``squeeze_jax.robot.scene.default_scene_path()``).
      n_distractors: number of distractor geoms.
      like: a model compiled from ``path`` with edits made in memory (a cell's
        ``scene.mj_model``: ``load_cell`` moves the camera, sets its intrinsics and
        resolution, resizes the target plate). Its values are written into the spec
        (``_replay_edits``), which must then compile to exactly ``like`` (every array
        equal, else ``RuntimeError``) before the DR geoms are added, so the DR model's
        nominal look is ``like``'s.
      camera: park the DR geoms 50 m behind this camera (of ``like``, or of the MJCF);
        None: at (0, -50, 0), behind the shipped scene's camera.
    """
    n_distractors = check_int_in("n_distractors", n_distractors, 0, 64)
    path = Path(path) if path is not None else default_scene_path()
    if not path.exists():
        raise ValueError(f"path: no MJCF at {path}")
    spec = mujoco.MjSpec.from_file(str(path))
    if like is None:
        base = mujoco.MjModel.from_xml_path(str(path))
    else:
        if not isinstance(like, mujoco.MjModel):
            raise ValueError(f"like: a mujoco.MjModel, got {type(like)}")
        base = like
        _replay_edits(spec, like, path)
    hidden = list(_HIDDEN_POS) if camera is None else _behind_camera(base, camera)
    world = spec.worldbody
    box = mujoco.mjtGeom.mjGEOM_BOX
    common = dict(contype=0, conaffinity=0, group=0, pos=hidden)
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
    if held:
        grip = [g for g in range(base.ngeom) if base.geom_group[g] == 1]
        if not grip:
            raise ValueError("held: the scene has no gripper geoms (group 1) to attach them to")
        body_name = mujoco.mj_id2name(base, mujoco.mjtObj.mjOBJ_BODY, base.geom_bodyid[grip[0]])
        body = spec.body(body_name)
        for name, t in zip(HELD, (box, mujoco.mjtGeom.mjGEOM_CYLINDER, box), strict=True):
            body.add_geom(
                name=name,
                type=t,
                size=[0.02, 0.02, 0.02],
                rgba=[0.5, 0.5, 0.5, 1],
                contype=0,
                conaffinity=0,
                group=_HIDDEN_GROUP,
                mass=0.0,
            )
    spec.stat.extent = base.stat.extent
    spec.stat.center = base.stat.center
    spec.stat.meansize = base.stat.meansize
    m = spec.compile()
    if m.nq != base.nq or m.njnt != base.njnt or m.nbody != base.nbody:
        raise RuntimeError("build_dr_model: the DR geoms changed the scene's joints or bodies")
    return m


def camera_T_W(m: mujoco.MjModel, camera: str) -> np.ndarray:
    """The OpenCV optical frame of ``camera`` in the MuJoCo world (at qpos = 0)."""
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam < 0:
        raise ValueError(f"camera: no camera {camera!r} in the model")
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    T = np.eye(4)
    T[:3, :3] = d.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = d.cam_xpos[cam]
    return T


def _behind_camera(m: mujoco.MjModel, camera: str) -> list[float]:
    T = camera_T_W(m, camera)
    return [float(v) for v in T[:3, 3] - 50.0 * T[:3, 2]]


def dr_frame(T_W_C, center_W) -> np.ndarray:
    """T_W_F: the frame F in which ``Randomizer`` draws the light and the wall (the shipped
    scene's world), placed in another scene's world W so that its camera looks at the
    workspace as the shipped camera does: F's y axis is the camera's horizontal viewing
    direction, z is up, and the workspace centre ``center_W`` sits at F's (0.3, 0, 0.2)
    (the shipped scene's; its camera is at (0.3, -1, 0.2) looking along +y)."""
    T_W_C = np.asarray(T_W_C, np.float64)
    fwd = np.asarray(center_W, np.float64) - T_W_C[:3, 3]
    fwd[2] = 0.0
    if np.linalg.norm(fwd) < 1e-6:  # looking straight down: the optical axis's heading
        fwd = T_W_C[:3, 2] * np.array([1.0, 1.0, 0.0])
    if np.linalg.norm(fwd) < 1e-9:
        fwd = np.array([0.0, 1.0, 0.0])
    y = fwd / np.linalg.norm(fwd)
    z = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = np.asarray(center_W, np.float64) - T[:3, :3] @ _SHIPPED_CENTER
    return T


_SHIPPED_CENTER = np.array([0.3, 0.0, 0.2])  # the light's aim point in the shipped scene


def _model_arrays(m: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for f in dir(m):
        if f.startswith("_"):
            continue
        try:
            v = getattr(m, f)
        except Exception:  # noqa: BLE001, S112 - properties that cannot be read
            continue
        if isinstance(v, np.ndarray):
            out[f] = v
    for f in ("offwidth", "offheight"):
        out[f"vis.global_.{f}"] = np.array(getattr(m.vis.global_, f))
    for f in ("extent", "center", "meansize"):
        out[f"stat.{f}"] = np.array(getattr(m.stat, f))
    return out


def _differs(a, b, fields, i) -> bool:
    return any(not np.array_equal(getattr(a, f)[i], getattr(b, f)[i]) for f in fields)


def _set_quat_pose(elem, pos, quat) -> None:
    elem.pos = np.array(pos, np.float64)
    elem.quat = np.array(quat, np.float64)
    elem.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT


def _replay_edits(spec: mujoco.MjSpec, like: mujoco.MjModel, path: Path) -> None:
    """Write into ``spec`` (of ``path``) the values by which ``like`` differs from the
    plain compile of ``path``: the cameras' poses, modes, resolutions and intrinsics, the
    poses and sizes of named geoms and sites, body poses and the offscreen buffer size.
    ``spec`` must then compile to ``like`` exactly (checked)."""
    m0 = spec.compile()
    if (m0.ncam, m0.ngeom, m0.nsite, m0.nbody, m0.nq) != (
        like.ncam,
        like.ngeom,
        like.nsite,
        like.nbody,
        like.nq,
    ):
        raise RuntimeError(f"like: not a model of {path} (other element counts)")

    def named(kind, i, name):
        if not name:
            raise RuntimeError(f"like: unnamed {kind} {i} differs from {path}'s")
        return getattr(spec, kind)(name)

    cam_fields = [f for f in dir(like) if f.startswith("cam_")]
    for i in range(like.ncam):
        if not _differs(m0, like, cam_fields, i):
            continue
        c = named("camera", i, like.camera(i).name)
        _set_quat_pose(c, like.cam_pos[i], like.cam_quat[i])
        c.mode = mujoco.mjtCamLight(int(like.cam_mode[i]))
        intr = ("cam_resolution", "cam_sensorsize", "cam_intrinsic", "cam_fovy")
        if _differs(m0, like, intr, i):
            c.resolution = np.array(like.cam_resolution[i], np.float64)
            c.sensor_size = np.array(like.cam_sensorsize[i], np.float64)
            c.focal_length = np.array(like.cam_intrinsic[i][:2], np.float64)
            c.principal_length = np.array(like.cam_intrinsic[i][2:], np.float64)
            c.focal_pixel = np.zeros(2)
            c.principal_pixel = np.zeros(2)
    for kind, n, pre in (("geom", like.ngeom, "geom_"), ("site", like.nsite, "site_")):
        for i in range(n):
            if not _differs(m0, like, [pre + "pos", pre + "quat", pre + "size"], i):
                continue
            e = named(kind, i, getattr(like, kind)(i).name)
            _set_quat_pose(e, getattr(like, pre + "pos")[i], getattr(like, pre + "quat")[i])
            e.size = np.array(getattr(like, pre + "size")[i], np.float64)
    for i in range(1, like.nbody):
        if _differs(m0, like, ["body_pos", "body_quat"], i):
            _set_quat_pose(named("body", i, like.body(i).name), like.body_pos[i], like.body_quat[i])
    g = spec.visual.global_
    g.offwidth = int(like.vis.global_.offwidth)
    g.offheight = int(like.vis.global_.offheight)
    got, want = _model_arrays(spec.compile()), _model_arrays(like)
    bad = sorted(
        k
        for k in got.keys() | want.keys()
        if k not in got
        or k not in want
        or not (got[k].shape == want[k].shape and np.array_equal(got[k], want[k], equal_nan=True))
    )
    if bad:
        raise RuntimeError(
            f"build_dr_model: could not rebuild the edited model of {path} from its MJCF "
            f"(these arrays differ: {', '.join(bad[:12])})"
        )


def _gripper_box(m: mujoco.MjModel, gripper, held_geom) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half extents (3,) of the gripper geoms' bounding spheres' box, in the
    frame of the body that holds the occluders (at qpos0)."""
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    b = m.geom_bodyid[held_geom]
    R, p = d.xmat[b].reshape(3, 3), d.xpos[b]
    local = (d.geom_xpos[gripper] - p) @ R  # R^T (x - p), row-wise
    r = m.geom_rbound[gripper][:, None]
    lo, hi = (local - r).min(0), (local + r).max(0)
    return (lo + hi) / 2, (hi - lo) / 2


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
      camera: the camera's name in ``model`` (``scene.names[1]``).
      frame: None (the shipped scene) or T_W_F (4, 4), where the light and the wall
        drawn in the shipped scene's world F go in this model's world W (``dr_frame``).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        K,
        image_size=(640, 480),
        camera: str = "realsense",
        frame=None,
    ):
        if not isinstance(model, mujoco.MjModel):
            raise ValueError(f"model: a mujoco.MjModel, got {type(model)}")
        m = self.model = model
        self.K = np.asarray(K, np.float64)
        self.image_size = tuple(int(v) for v in image_size)
        self.frame = None if frame is None else np.asarray(frame, np.float64)
        if self.frame is not None and self.frame.shape != (4, 4):
            raise ValueError(f"frame: a (4, 4) transform, got shape {self.frame.shape}")

        def gid(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.wall = gid("dr_wall")
        if self.wall < 0:
            raise ValueError("model: no 'dr_wall' geom; build it with build_dr_model()")
        self.distractors = []
        while (g := gid(f"dr_distractor_{len(self.distractors)}")) >= 0:
            self.distractors.append(g)
        if self.frame is not None:
            # The DR geoms are compiled unrotated, so MuJoCo copies their orientation from
            # the world body (geom_sameframe) and ignores geom_quat: the wall's yaw and the
            # distractors' rotations draw nothing. A cell's DR model honours them (the
            # shipped scene's frames stay as they were rendered).
            for g in (self.wall, *self.distractors):
                m.geom_sameframe[g] = 0
        self.held = [gid(n) for n in HELD] if gid(HELD[0]) >= 0 else []
        self.plate = [g for g in range(m.ngeom) if m.geom_group[g] == 4]
        for g in self.held:  # compiled at the body's origin: draw their geom_pos / quat
            m.geom_sameframe[g] = 0
        self.table = gid("table")
        self.table_mat = int(m.geom_matid[self.table]) if self.table >= 0 else -1
        dr = {self.wall, *self.distractors, *self.held}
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
                "geom_group",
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
        self.T_W_C = camera_T_W(m, camera)  # OpenCV camera frame C in the MuJoCo world W
        self._grip_box = _gripper_box(m, self.gripper, self.held[0]) if self.held else None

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
            pos = np.array([0.3, 0.0, 0.2]) - rng.uniform(1.0, 2.5) * d
            if self.frame is not None:
                d, pos = self.frame[:3, :3] @ d, self.frame[:3, :3] @ pos + self.frame[:3, 3]
            m.light_dir[i] = d
            m.light_pos[i] = pos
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
            yaw = rng.uniform(-25 * _D, 25 * _D)
            m.geom_quat[self.wall] = _yaw_quat(yaw)
            if self.frame is not None:
                F = self.frame
                p = F[:3, :3] @ m.geom_pos[self.wall] + F[:3, 3]
                m.geom_pos[self.wall] = (p[0], p[1], 0.0)
                m.geom_quat[self.wall] = _yaw_quat(yaw + np.arctan2(F[1, 0], F[0, 0]))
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

    def occlude(self, rng: np.random.Generator, p_plate: float, p_held: float) -> tuple:
        """Draw the frame's occluders on top of its look (``nominal`` or ``randomize``):
        the target plate (geom group 4, as ``Renderer(marker=True)`` draws it) with
        probability ``p_plate``, and with probability ``p_held`` one held occluder crossing
        the gripper: a plate (half sides 3-10 cm, 2-6 mm thick), a cylinder (a cable or a
        tool: radius 0.6-3 cm, half length 4-15 cm) or a box (half sides 2-6 cm), its
        centre uniform in the gripper's bounding box (90 %), its orientation uniform, its
        colour random. Returns ``(plate, held)``: whether the plate is drawn, and the held
        occluder's index in ``HELD`` (-1: none). Draws nothing from ``rng`` when both
        probabilities are 0."""
        if p_plate <= 0 and p_held <= 0:
            return False, -1
        m = self.model
        plate = bool(rng.random() < p_plate)
        if plate:
            if not self.plate:
                raise ValueError("occlude: the model has no target plate (geom group 4)")
            m.geom_group[self.plate] = _SHOWN
        kind = -1
        if rng.random() < p_held:
            if not self.held:
                raise ValueError("occlude: no held occluders; build_dr_model(..., held=True)")
            kind = int(rng.integers(0, 3))
            if kind == 0:
                size = [rng.uniform(0.03, 0.10), rng.uniform(0.03, 0.10), rng.uniform(0.002, 0.006)]
            elif kind == 1:
                size = [rng.uniform(0.006, 0.03), rng.uniform(0.04, 0.15), 0.0]
            else:
                size = list(rng.uniform(0.02, 0.06, 3))
            c, h = self._grip_box
            g = self.held[kind]
            m.geom_size[g] = size
            m.geom_pos[g] = c + rng.uniform(-0.9, 0.9, 3) * h
            m.geom_quat[g] = _rand_rotation_quat(rng)
            m.geom_rgba[g, :3] = rng.uniform(0.0, 1.0, 3)
            m.geom_group[g] = _SHOWN
        return plate, kind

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
