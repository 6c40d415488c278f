"""The eye-to-hand scene: everything the jitted code needs, compiled from one MJCF.

``load_scene()`` reads ``assets/gen3_lite_scene.xml`` with MuJoCo and extracts, from the
compiled ``MjModel`` alone, the kinematic chain of the tool frame, the joint limits, the
collision capsules and the pairs MuJoCo would test, the camera extrinsic and intrinsics, the
ArUco marker pose and the model points used by the ADD metric (paper Eq. 1). The result is a
small pytree of arrays (a ``Scene``) that can be passed to ``jax.jit``-ed functions; the
``MjModel`` and the MJX model ride along as static, non-traced fields.

Frames (DESIGN §2): R robot base, E tool frame (site ``tool_frame``), C camera optical frame
(OpenCV: x right, y down, z forward), M marker frame (site ``marker``).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import io
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from squeeze_jax.robot.mesh_capsules import geom_capsule

__all__ = ["Scene", "load_scene", "default_scene_path", "JOINT_NAMES", "Q_HOME"]

JOINT_NAMES = tuple(f"joint_{i}" for i in range(1, 7))
# MoveIt "home" of the Gen3 Lite (kortex_description).
Q_HOME = (0.0, -0.28, 1.309, 0.0, -1.047, 0.0)

_HERE = Path(__file__).resolve().parents[1]  # the package folder


def default_scene_path() -> Path:
    """Path of the shipped MJCF (``assets/gen3_lite_scene.xml``)."""
    for base in (_HERE.parent / "assets", _HERE / "assets"):
        p = base / "gen3_lite_scene.xml"
        if p.exists():
            return p
    raise FileNotFoundError("assets/gen3_lite_scene.xml not found next to the squeeze_jax package")


@struct.dataclass
class Scene:
    """Arrays compiled from the MJCF. All lengths in metres, frames as in DESIGN §2.

    Kinematic chain (n revolute joints, ``n_joints``): frame ``k`` (k = 1..n) is
    ``frame_{k-1} @ T_parent[k-1] @ Rot(axis[k-1], q[k-1])``, with frame 0 the base R and
    frame k at joint k's anchor. The tool frame is ``frame_n @ T_6_E`` (the ``6`` in the
    field names is the Gen3 Lite's last joint; for any arm it is the last one, n).
    """

    T_parent: jnp.ndarray  # (n, 4, 4) fixed transform before each joint
    joint_axis: jnp.ndarray  # (n, 3) unit axis of each hinge, in its own frame
    T_6_E: jnp.ndarray  # (4, 4) last joint frame -> tool frame E
    T_6_M: jnp.ndarray  # (4, 4) last joint frame -> marker frame M (ArUco plate)
    q_low: jnp.ndarray  # (n,)
    q_high: jnp.ndarray  # (n,)
    q_home: jnp.ndarray  # (n,)
    # Collision capsules: endpoints in their chain frame, radius, chain frame index (0..6).
    capsule_a: jnp.ndarray  # (G, 3)
    capsule_b: jnp.ndarray  # (G, 3)
    capsule_radius: jnp.ndarray  # (G,)
    capsule_frame: jnp.ndarray  # (G,) int, chain frame (0..n) each capsule is fixed to
    capsule_pairs: jnp.ndarray  # (P, 2) int, pairs MuJoCo would test
    plane_capsules: jnp.ndarray  # (Q,) int, capsules tested against the table plane
    plane_normal_R: jnp.ndarray  # (3,)
    plane_offset: jnp.ndarray  # () plane is {x : n . x = offset}
    # Camera.
    T_C_R: jnp.ndarray  # (4, 4) true extrinsic, base in camera optical frame
    K: jnp.ndarray  # (3, 3) intrinsics
    # Model points.
    points_E: jnp.ndarray  # (M, 3) ADD points on the gripper surface, in E
    normals_E: jnp.ndarray  # (M, 3) outward surface normal at each point, in E
    keypoints_E: jnp.ndarray  # (9, 3) gripper box corners + centroid, in E
    # Static (not traced) fields.
    image_size: tuple[int, int] = struct.field(pytree_node=False, default=(640, 480))
    capsule_names: tuple[str, ...] = struct.field(pytree_node=False, default=())
    joint_names: tuple[str, ...] = struct.field(pytree_node=False, default=JOINT_NAMES)
    marker_side: float = struct.field(pytree_node=False, default=0.2)  # ArUco side (m)
    # Collision geoms replaced by a capsule that contains them (cylinders, boxes, meshes).
    fitted_geoms: tuple[str, ...] = struct.field(pytree_node=False, default=())
    names: tuple[str, str, str] = struct.field(  # (tool site, camera, target site)
        pytree_node=False, default=("tool_frame", "realsense", "marker")
    )
    # Kinematics backend: "chain" (the compiled product above) or "mjx" (``mjx.kinematics``
    # and MJX's Jacobians on ``mj_model``; ``kinematics.with_backend``).
    kinematics: str = struct.field(pytree_node=False, default="chain")
    # Body ids of the chain: the base (0 = world) and each joint's body, in joint order.
    chain_bodies: tuple[int, ...] = struct.field(pytree_node=False, default=())
    chain_joints: tuple[int, ...] = struct.field(pytree_node=False, default=())  # joint ids
    # Joint kinds, "hinge" or "slide", where any joint slides; () means all hinges.
    joint_types: tuple[str, ...] = struct.field(pytree_node=False, default=())
    mj_model: Any = struct.field(pytree_node=False, default=None)

    @property
    def n_joints(self) -> int:
        """Number n of hinge joints of the chain (6 for the Gen3 Lite, 7 for a Gen3)."""
        return int(self.T_parent.shape[0])

    @property
    def T_R_C(self) -> jnp.ndarray:
        """Camera optical frame in the base frame."""
        from squeeze_jax.core import se3

        return se3.inverse_unchecked(self.T_C_R)

    @property
    def mjx_model(self):
        """The MJX model of ``mj_model`` (built once per MjModel)."""
        return to_mjx_model(self.mj_model)


@functools.lru_cache(maxsize=8)
def to_mjx_model(mj_model):
    import jax

    # The MJX model serves kinematics only (collisions are ours, on the capsules), so its
    # contacts are switched off: MJX has no collision function for some geom pairs.
    m = copy.deepcopy(mj_model)
    m.geom_contype[:] = 0
    m.geom_conaffinity[:] = 0
    # Concrete arrays even when first asked for under jit (the cache outlives the trace).
    with jax.ensure_compile_time_eval():
        return put_mjx_model(m)


def import_mjx():
    """Import ``mujoco.mjx`` without the notices it prints about optional backends."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def put_mjx_model(mj_model):
    return import_mjx().put_model(mj_model)


# --------------------------------------------------------------------------- compilation


def _T(pos, quat) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, dtype=np.float64))
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = pos
    return T


def world_T(m: mujoco.MjModel, d: mujoco.MjData, kind: str, i: int) -> np.ndarray:
    pos = getattr(d, f"{kind}_xpos" if kind != "body" else "xpos")[i]
    mat = getattr(d, f"{kind}_xmat" if kind != "body" else "xmat")[i]
    T = np.eye(4)
    T[:3, :3] = mat.reshape(3, 3)
    T[:3, 3] = pos
    return T


def _chain_bodies(m: mujoco.MjModel, body: int) -> list[int]:
    chain = []
    while body != 0:
        chain.append(body)
        body = int(m.body_parentid[body])
    return chain[::-1]


def base_body(m: mujoco.MjModel, site: str) -> int:
    """The robot base R: the first body on the chain to ``site`` if it has no joint, else
    the world (0)."""
    bodies = _chain_bodies(m, int(m.site_bodyid[m.site(site).id]))
    return bodies[0] if m.body_jntnum[bodies[0]] == 0 else 0


@functools.lru_cache(maxsize=8)
def base_world_T(m: mujoco.MjModel, site: str) -> np.ndarray:
    """T_W_R (4, 4) float64: the base's world pose (it has no joint, so any q gives it)."""
    b = base_body(m, site)
    if not b:
        return np.eye(4)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return world_T(m, d, "body", b)


def _filtered(m: mujoco.MjModel, b1: int, b2: int) -> bool:
    """MuJoCo's body-pair filter: same weld body, parent/child welds, explicit excludes."""
    w1, w2 = int(m.body_weldid[b1]), int(m.body_weldid[b2])
    if w1 == w2:
        return True
    p1 = int(m.body_weldid[m.body_parentid[w1]])
    p2 = int(m.body_weldid[m.body_parentid[w2]])
    filterparent = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    if filterparent and w1 != 0 and w2 != 0 and (w1 == p2 or w2 == p1):
        return True
    sig = (min(b1, b2) << 16) + max(b1, b2)
    return sig in set(int(s) for s in m.exclude_signature)


def _on_chain_subtree(m: mujoco.MjModel, body: int, chain: set[int]) -> bool:
    """True if ``body`` hangs rigidly (no joint on the way) below a body of the chain."""
    b = body
    while b != 0 and b not in chain:
        if m.body_jntnum[b] > 0:
            return False
        b = int(m.body_parentid[b])
    return b in chain


def _sample_box_surfaces(boxes: list[tuple[np.ndarray, np.ndarray]], n: int, seed: int):
    """Area-uniform samples on the faces of boxes given as (T_E_box, half_size).

    Returns points (n, 3) and their outward unit face normals (n, 3), both in E.
    """
    faces = []
    for T, h in boxes:
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            for sign in (-1.0, 1.0):
                faces.append((T, h, axis, u, v, sign, 4.0 * h[u] * h[v]))
    area = np.array([f[-1] for f in faces])
    rng = np.random.default_rng(seed)
    which = rng.choice(len(faces), size=n, p=area / area.sum())
    pts, normals = np.zeros((n, 3)), np.zeros((n, 3))
    for k, fi in enumerate(which):
        T, h, axis, u, v, sign, _ = faces[fi]
        p = np.zeros(3)
        p[axis] = sign * h[axis]
        p[u] = rng.uniform(-h[u], h[u])
        p[v] = rng.uniform(-h[v], h[v])
        pts[k] = T[:3, :3] @ p + T[:3, 3]
        normals[k] = T[:3, axis] * sign
    return pts, normals


_GEOM_NAMES = {
    mujoco.mjtGeom.mjGEOM_CAPSULE: "capsule",
    mujoco.mjtGeom.mjGEOM_SPHERE: "sphere",
    mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinder",
    mujoco.mjtGeom.mjGEOM_BOX: "box",
    mujoco.mjtGeom.mjGEOM_MESH: "mesh",
}
_JOINT_TYPES = {
    mujoco.mjtJoint.mjJNT_FREE: "free",
    mujoco.mjtJoint.mjJNT_BALL: "ball",
    mujoco.mjtJoint.mjJNT_SLIDE: "slide",
    mujoco.mjtJoint.mjJNT_HINGE: "hinge",
}


def _capsule_of_geom(gtype: int, size: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Segment endpoints (in the geom's frame), radius and exactness of a geom's capsule.

    Capsules are themselves; a sphere is a capsule of zero length (exact). A cylinder of
    radius r and half-length h becomes the capsule (r, h) on its axis: its side is exact
    and it reaches r beyond each flat end. A box of half-sizes (h1 >= h2 >= h3, after
    sorting the axes) becomes the capsule along its longest axis with half-length h1 and
    radius sqrt(h2^2 + h3^2), the smallest such capsule that contains the box. Fitted
    capsules contain their geom, so a collision flag can only be raised early, never missed.
    """
    z = np.zeros(3)
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return np.array([0, 0, -size[1]]), np.array([0, 0, size[1]]), float(size[0]), True
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return z.copy(), z.copy(), float(size[0]), True
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return np.array([0, 0, -size[1]]), np.array([0, 0, size[1]]), float(size[0]), False
    # box
    axis = int(np.argmax(size[:3]))
    others = [size[i] for i in range(3) if i != axis]
    end = np.zeros(3)
    end[axis] = size[axis]
    return -end, end, float(np.hypot(*others)), False


def _find_marker_side(m: mujoco.MjModel, site_id: int) -> float:
    """Side (m) of the ArUco plate: the box geom with the ``aruco`` material on the target
    site's body (twice its smaller in-plane half-size); 0.2 if the MJCF has none."""
    mat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, "aruco")
    body = int(m.site_bodyid[site_id])
    for g in range(m.ngeom):
        if mat >= 0 and m.geom_matid[g] == mat and m.geom_bodyid[g] == body:
            return float(2.0 * min(m.geom_size[g, 0], m.geom_size[g, 1]))
    return 0.2


def camera_numpy(m: mujoco.MjModel, d: mujoco.MjData, cam_id: int, T_R_W: np.ndarray):
    """The camera's extrinsic T_C_R (4, 4), intrinsics K (3, 3), both float64, and (W, H).

    MuJoCo's camera looks along its -z with y up; C is the OpenCV optical frame.
    """
    T_W_Cmj = world_T(m, d, "cam", cam_id)
    T_R_C = T_R_W @ T_W_Cmj @ np.diag([1.0, -1.0, -1.0, 1.0])
    T_C_R = np.linalg.inv(T_R_C)
    W, H = (int(v) for v in m.cam_resolution[cam_id])
    sx, sy = m.cam_sensorsize[cam_id]
    if sx <= 0 or sy <= 0:
        # No sensor model: square pixels from the vertical field of view, centred.
        f = 0.5 * H / np.tan(np.deg2rad(m.cam_fovy[cam_id]) / 2)
        K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    else:
        # MuJoCo's principal offset (px, py) puts the principal point at
        # (W/2 - 0.5 - px, H/2 - 0.5 - py) in OpenCV's pixel convention (integer pixel
        # centres, y down), as its renderer draws it (checked in tests/perception/test_render.py).
        fx_l, fy_l, px_l, py_l = m.cam_intrinsic[cam_id]
        K = np.array(
            [
                [fx_l * W / sx, 0, W / 2 - 0.5 - px_l * W / sx],
                [0, fy_l * H / sy, H / 2 - 0.5 - py_l * H / sy],
                [0, 0, 1.0],
            ]
        )

    return T_C_R, K, (W, H)


def load_scene(
    path: str | Path | None = None,
    *,
    n_points: int = 500,
    points_seed: int = 0,
    site: str = "tool_frame",
    camera: str = "realsense",
    target: str = "marker",
    q_home=None,
    mj_model: mujoco.MjModel | None = None,
    dtype=jnp.float32,
) -> Scene:
    """Compile the MJCF at ``path`` (default: the shipped Gen3 Lite scene) into a ``Scene``.

    The arm is the chain of bodies from the world to ``site``'s body: it must hold 6 or
    more hinge joints, one per body (bodies without joints are folded into the fixed
    transforms). A hinge need not sit at its body's origin (the chain frame is put at the
    joint's anchor) and ``qpos0`` (the MJCF's ``ref``) need not be zero (``q`` is MuJoCo's
    ``qpos``). Free, ball and slide joints, and bodies with several joints, are refused
    with a message naming the joint. Collision geoms on the arm may be capsules, spheres
    (exact), cylinders and boxes (replaced by the smallest capsule along their axis that
    contains them, see ``_capsule_of_geom``) and meshes (a capsule holding every vertex,
    ``mesh_capsules``), listed in ``Scene.fitted_geoms``; other geom types are refused.

    Args:
      path: MJCF (or URDF) file.
      n_points: number M of ADD model points on the gripper surface (paper: 500).
      points_seed: seed of the model-point sampler (points are drawn once per scene).
      site: the end-effector site (frame E).
      camera: the eye-to-hand camera, by name.
      target: the site of the ArUco target (frame M); the tool frame if absent.
      q_home: home configuration (n,); default the Gen3 Lite's MoveIt home for the
        shipped scene, else the keyframe named ``home`` if the MJCF has one, else ``qpos0``.
      mj_model: an already compiled model of ``path`` (``load_cell`` edits one in memory).
      dtype: float dtype of the arrays (float32 by default; float64 needs jax x64).
    """
    if n_points < 1:
        raise ValueError(f"n_points: must be >= 1, got {n_points}")
    path = Path(path) if path is not None else default_scene_path()
    if mj_model is None:
        if not path.exists():
            raise FileNotFoundError(f"path: no MJCF at {path}")
        m = mujoco.MjModel.from_xml_path(str(path))
    else:
        m = mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = 0.0  # the chain is compiled at q = 0 (MuJoCo turns hinges by q - qpos0)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)

    def names_of(obj, count):
        return [mujoco.mj_id2name(m, obj, i) for i in range(count)]

    site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if site_id < 0:
        have = [n for n in names_of(mujoco.mjtObj.mjOBJ_SITE, m.nsite) if n]
        raise ValueError(f"site: no site named {site!r} in {path.name} (sites: {have})")
    if cam_id < 0:
        have = [n for n in names_of(mujoco.mjtObj.mjOBJ_CAMERA, m.ncam) if n]
        raise ValueError(f"camera: no camera named {camera!r} in {path.name} (cameras: {have})")

    # ---- kinematic chain: one segment per joint, frames at the joint anchors.
    bodies = _chain_bodies(m, int(m.site_bodyid[site_id]))
    chain_joints = []
    for b in bodies:
        for j in range(int(m.body_jntadr[b]), int(m.body_jntadr[b] + m.body_jntnum[b])):
            kind = _JOINT_TYPES.get(int(m.jnt_type[j]), str(m.jnt_type[j]))
            if kind not in ("hinge", "slide"):
                raise ValueError(
                    f"path: joint {m.joint(j).name!r} on the chain to {site!r} is a {kind} "
                    "joint; a serial chain of hinge and slide joints is needed"
                )
            chain_joints.append(j)
    for e in range(m.neq):
        if m.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT and (
            m.eq_obj1id[e] in chain_joints or m.eq_obj2id[e] in chain_joints
        ):
            raise ValueError(
                f"path: equality {m.equality(e).name or e!r} couples chain joints; coupled "
                "joints are not supported (kinematics does not solve constraints)"
            )
    if len(chain_joints) < 6:
        raise ValueError(
            f"path: {len(chain_joints)} joints from the world to {site!r}; a 6-DoF "
            "tool pose needs at least 6"
        )
    if m.nq != len(chain_joints) or m.nv != len(chain_joints):
        raise ValueError(
            f"path: the model has {m.nq} position coordinates but {len(chain_joints)} chain "
            f"joints to {site!r}; joints off the chain are not supported"
        )
    joint_bodies = [int(m.jnt_bodyid[j]) for j in chain_joints]
    base = base_body(m, site)
    T_W_R = world_T(m, d, "body", base) if base else np.eye(4)
    T_R_W = np.linalg.inv(T_W_R)

    T_parent, axes, q_low, q_high, frame_world = [], [], [], [], [T_W_R]
    frame_of_body: dict[int, int] = {base: 0}
    prev_world = T_W_R
    types = []
    for k, (j, b) in enumerate(zip(chain_joints, joint_bodies), start=1):
        slide = m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE
        types.append("slide" if slide else "hinge")
        T_W_anchor = world_T(m, d, "body", b)  # the body at q = 0
        if np.linalg.norm(m.jnt_pos[j]) > 0:
            T_anchor = np.eye(4)
            T_anchor[:3, 3] = m.jnt_pos[j]
            T_W_anchor = T_W_anchor @ T_anchor
        T_parent.append(np.linalg.inv(prev_world) @ T_W_anchor)
        axes.append(m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]))
        unlimited = 1.0 if slide else np.pi  # m or rad
        q_low.append(m.jnt_range[j, 0] if m.jnt_limited[j] else -unlimited)
        q_high.append(m.jnt_range[j, 1] if m.jnt_limited[j] else unlimited)
        frame_of_body[b] = k  # a body's geoms ride on the frame of its last joint
        frame_world.append(T_W_anchor)
        prev_world = T_W_anchor
    names = tuple(m.joint(j).name for j in chain_joints)
    n_joints = len(chain_joints)
    joint_types = tuple(types) if "slide" in types else ()

    if q_home is None:
        key_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
        if names == JOINT_NAMES and path.resolve() == default_scene_path().resolve():
            q_home = Q_HOME
        elif key_id >= 0:
            q_home = m.key_qpos[key_id]
        else:
            q_home = m.qpos0
    q_home = np.asarray(q_home, dtype=np.float64)
    if q_home.shape != (n_joints,) or not np.all(np.isfinite(q_home)):
        raise ValueError(f"q_home: need {n_joints} finite joint angles, got {q_home.tolist()}")
    if np.any(q_home < np.array(q_low) - 1e-9) or np.any(q_home > np.array(q_high) + 1e-9):
        raise ValueError(f"q_home: {q_home.tolist()} is outside the joint limits")

    T_W_6 = prev_world
    T_6_W = np.linalg.inv(T_W_6)
    T_6_E = T_6_W @ world_T(m, d, "site", site_id)
    marker_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, target)
    T_6_M = T_6_W @ world_T(m, d, "site", marker_id) if marker_id >= 0 else T_6_E
    marker_side = _find_marker_side(m, marker_id) if marker_id >= 0 else 0.2

    def frame_and_offset(body: int) -> tuple[int, np.ndarray]:
        """Chain frame index of ``body`` and the fixed transform from that frame to it."""
        b = body
        while b not in frame_of_body:
            b = int(m.body_parentid[b])
        k = frame_of_body[b]
        return k, np.linalg.inv(frame_world[k]) @ world_T(m, d, "body", body)

    # ---- collision capsules on the arm, pairs as MuJoCo filters them, the table plane.
    chain_set = set(bodies)
    caps, cap_geom, cap_names, fitted = [], [], [], []
    plane_geom = None
    for g in range(m.ngeom):
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        b = int(m.geom_bodyid[g])
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and b == 0:
            plane_geom = g
            continue
        if b not in chain_set and not _on_chain_subtree(m, b, chain_set):
            continue
        gtype = int(m.geom_type[g])
        if gtype not in _GEOM_NAMES:
            raise ValueError(
                f"path: collision geom {m.geom(g).name or g!r} on the arm is a "
                f"{mujoco.mjtGeom(gtype).name[7:].lower()}; capsules, spheres, cylinders, "
                "boxes and meshes are supported (set its contype and conaffinity to 0 to skip it)"
            )
        k, T_frame_body = frame_and_offset(b)
        T_frame_geom = T_frame_body @ _T(m.geom_pos[g], m.geom_quat[g])
        if gtype == mujoco.mjtGeom.mjGEOM_MESH:  # its vertices are in the geom's frame
            a_g, b_g, r, fit = geom_capsule(m, g)  # fit: the geom's or the mesh's name
        else:
            a_g, b_g, r, exact = _capsule_of_geom(gtype, m.geom_size[g])
            fit = "" if exact else m.geom(g).name or str(g)
        a = T_frame_geom @ np.append(a_g, 1.0)
        bb = T_frame_geom @ np.append(b_g, 1.0)
        caps.append((k, a[:3], bb[:3], r))
        cap_geom.append(g)
        cap_names.append(m.geom(g).name)
        fitted += [fit] if fit else []

    def compatible(g1, g2):
        return bool(
            (m.geom_contype[g1] & m.geom_conaffinity[g2])
            or (m.geom_contype[g2] & m.geom_conaffinity[g1])
        )

    pairs = []
    for i in range(len(cap_geom)):
        for j in range(i + 1, len(cap_geom)):
            gi, gj = cap_geom[i], cap_geom[j]
            if compatible(gi, gj) and not _filtered(m, m.geom_bodyid[gi], m.geom_bodyid[gj]):
                pairs.append((i, j))
    plane_caps = []
    if plane_geom is not None:
        plane_caps = [
            i
            for i, g in enumerate(cap_geom)
            if compatible(g, plane_geom) and not _filtered(m, 0, m.geom_bodyid[g])
        ]
        T_R_plane = T_R_W @ world_T(m, d, "geom", plane_geom)
        n_R = T_R_plane[:3, 2]
        offset = float(n_R @ T_R_plane[:3, 3])
    else:
        n_R, offset = np.array([0.0, 0.0, 1.0]), -1e6

    # Capsule endpoints are stored per chain frame; frames come from the chain itself.
    cap_frame = np.array([c[0] for c in caps], dtype=np.int32)

    T_C_R, K, (W, H) = camera_numpy(m, d, cam_id, T_R_W)

    # ---- model points (ADD, Eq. 1) and the gripper keypoints, in the tool frame E.
    T_W_E = world_T(m, d, "site", site_id)
    T_E_W = np.linalg.inv(T_W_E)
    ee_body = joint_bodies[-1]
    boxes = []
    for g in range(m.ngeom):
        if (
            m.geom_bodyid[g] == ee_body
            and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
            and m.geom_group[g] == 1
        ):
            boxes.append((T_E_W @ world_T(m, d, "geom", g), m.geom_size[g].copy()))
    if not boxes:
        raise ValueError("path: no gripper boxes (group 1) on the end-effector body")
    points_E, normals_E = _sample_box_surfaces(boxes, n_points, points_seed)
    corners = []
    for T, h in boxes:
        for sx_ in (-1, 1):
            for sy_ in (-1, 1):
                for sz_ in (-1, 1):
                    corners.append(T[:3, :3] @ (h * np.array([sx_, sy_, sz_])) + T[:3, 3])
    corners = np.array(corners)
    lo, hi = corners.min(0), corners.max(0)
    box_corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    keypoints_E = np.vstack([box_corners, (lo + hi) / 2])

    a = lambda x: jnp.asarray(np.asarray(x, dtype=np.float64), dtype=dtype)  # noqa: E731
    return Scene(
        T_parent=a(np.stack(T_parent)),
        joint_axis=a(np.stack(axes)),
        T_6_E=a(T_6_E),
        T_6_M=a(T_6_M),
        q_low=a(q_low),
        q_high=a(q_high),
        q_home=a(q_home),
        capsule_a=a([c[1] for c in caps]),
        capsule_b=a([c[2] for c in caps]),
        capsule_radius=a([c[3] for c in caps]),
        capsule_frame=jnp.asarray(cap_frame),
        capsule_pairs=jnp.asarray(np.array(pairs, dtype=np.int32).reshape(-1, 2)),
        plane_capsules=jnp.asarray(np.array(plane_caps, dtype=np.int32)),
        plane_normal_R=a(n_R),
        plane_offset=a(offset),
        T_C_R=a(T_C_R),
        K=a(K),
        points_E=a(points_E),
        normals_E=a(normals_E),
        keypoints_E=a(keypoints_E),
        image_size=(W, H),
        capsule_names=tuple(cap_names),
        joint_names=names,
        marker_side=marker_side,
        fitted_geoms=tuple(fitted),
        names=(site, camera, target if marker_id >= 0 else site),
        chain_bodies=(int(base), *(int(b) for b in joint_bodies)),
        chain_joints=tuple(int(j) for j in chain_joints),
        joint_types=joint_types,
        mj_model=m,
    )
