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
import functools
import io
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

__all__ = ["Scene", "load_scene", "default_scene_path", "JOINT_NAMES", "Q_HOME"]

JOINT_NAMES = tuple(f"joint_{i}" for i in range(1, 7))
# MoveIt "home" of the Gen3 Lite (kortex_description).
Q_HOME = (0.0, -0.28, 1.309, 0.0, -1.047, 0.0)

_HERE = Path(__file__).resolve().parent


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

    Kinematic chain (6 revolute joints): frame ``k`` (k = 1..6) is
    ``frame_{k-1} @ T_parent[k-1] @ Rot(axis[k-1], q[k-1])``, with frame 0 the base R.
    The tool frame is ``frame_6 @ T_6_E``.
    """

    T_parent: jnp.ndarray  # (6, 4, 4) fixed transform before each joint
    joint_axis: jnp.ndarray  # (6, 3) unit axis of each hinge, in its own frame
    T_6_E: jnp.ndarray  # (4, 4) last joint frame -> tool frame E
    T_6_M: jnp.ndarray  # (4, 4) last joint frame -> marker frame M (ArUco plate)
    q_low: jnp.ndarray  # (6,)
    q_high: jnp.ndarray  # (6,)
    q_home: jnp.ndarray  # (6,)
    # Collision capsules: endpoints in their chain frame, radius, chain frame index (0..6).
    capsule_a: jnp.ndarray  # (G, 3)
    capsule_b: jnp.ndarray  # (G, 3)
    capsule_radius: jnp.ndarray  # (G,)
    capsule_frame: jnp.ndarray  # (G,) int, chain frame each capsule is fixed to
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
    mj_model: Any = struct.field(pytree_node=False, default=None)

    @property
    def T_R_C(self) -> jnp.ndarray:
        """Camera optical frame in the base frame."""
        from squeeze_jax import se3

        return se3._inverse(self.T_C_R)

    @property
    def mjx_model(self):
        """The MJX model of ``mj_model`` (built once per MjModel)."""
        return _mjx_model(self.mj_model)


@functools.lru_cache(maxsize=8)
def _mjx_model(mj_model):
    return put_mjx_model(mj_model)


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


def _world_T(m: mujoco.MjModel, d: mujoco.MjData, kind: str, i: int) -> np.ndarray:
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


def load_scene(
    path: str | Path | None = None,
    *,
    n_points: int = 500,
    points_seed: int = 0,
    site: str = "tool_frame",
    camera: str = "realsense",
    dtype=jnp.float32,
) -> Scene:
    """Compile the MJCF at ``path`` (default: the shipped Gen3 Lite scene) into a ``Scene``.

    Args:
      path: MJCF file. Its arm must be a chain of 6 hinge joints ending at ``site``.
      n_points: number M of ADD model points on the gripper surface (paper: 500).
      points_seed: seed of the model-point sampler (points are drawn once per scene).
      site: the end-effector site (frame E).
      camera: the eye-to-hand camera.
      dtype: float dtype of the arrays (float32 by default; float64 needs jax x64).
    """
    if n_points < 1:
        raise ValueError(f"n_points: must be >= 1, got {n_points}")
    path = Path(path) if path is not None else default_scene_path()
    if not path.exists():
        raise FileNotFoundError(f"path: no MJCF at {path}")
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)

    site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if site_id < 0:
        raise ValueError(f"site: no site named {site!r} in {path.name}")
    if cam_id < 0:
        raise ValueError(f"camera: no camera named {camera!r} in {path.name}")

    # ---- kinematic chain: split the body path into 6 joint segments.
    bodies = _chain_bodies(m, int(m.site_bodyid[site_id]))
    joint_bodies = [b for b in bodies if m.body_jntnum[b] > 0]
    if len(joint_bodies) != 6 or any(m.body_jntnum[b] != 1 for b in joint_bodies):
        raise ValueError(f"path: expected 6 single-hinge bodies up to {site!r}")
    base_body = bodies[0] if m.body_jntnum[bodies[0]] == 0 else 0
    T_W_R = _world_T(m, d, "body", base_body) if base_body else np.eye(4)
    T_R_W = np.linalg.inv(T_W_R)

    T_parent, axes, q_low, q_high = [], [], [], []
    frame_of_body: dict[int, tuple[int, np.ndarray]] = {base_body: (0, np.eye(4))}
    prev_world = T_W_R
    for k, b in enumerate(joint_bodies, start=1):
        j = int(m.body_jntadr[b])
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"path: joint {m.joint(j).name} is not a hinge")
        if np.linalg.norm(m.jnt_pos[j]) > 1e-12:
            raise ValueError(f"path: joint {m.joint(j).name} must sit at its body origin")
        # The body's pose at q = 0 relative to the previous joint frame (folds fixed bodies).
        T_W_b0 = _world_T(m, d, "body", b)  # d is at qpos0 = 0
        T_parent.append(np.linalg.inv(prev_world) @ T_W_b0)
        axes.append(m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]))
        q_low.append(m.jnt_range[j, 0] if m.jnt_limited[j] else -np.pi)
        q_high.append(m.jnt_range[j, 1] if m.jnt_limited[j] else np.pi)
        frame_of_body[b] = (k, np.eye(4))
        prev_world = T_W_b0
    if np.any(m.qpos0 != 0):
        raise ValueError("path: qpos0 must be zero for the chain compiler")
    names = tuple(m.joint(int(m.body_jntadr[b])).name for b in joint_bodies)
    if names != JOINT_NAMES:
        raise ValueError(f"path: joints must be named {JOINT_NAMES}, got {names}")

    T_W_6 = prev_world
    T_6_W = np.linalg.inv(T_W_6)
    T_6_E = T_6_W @ _world_T(m, d, "site", site_id)
    marker_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "marker")
    T_6_M = T_6_W @ _world_T(m, d, "site", marker_id) if marker_id >= 0 else T_6_E

    def frame_and_offset(body: int) -> tuple[int, np.ndarray]:
        """Chain frame index of ``body`` and the fixed transform from that frame to it."""
        b = body
        while b not in frame_of_body:
            b = int(m.body_parentid[b])
        k, _ = frame_of_body[b]
        T_W_frame = T_W_R if k == 0 else _world_T(m, d, "body", joint_bodies[k - 1])
        return k, np.linalg.inv(T_W_frame) @ _world_T(m, d, "body", body)

    # ---- collision capsules on the arm, pairs as MuJoCo filters them, the table plane.
    chain_set = set(bodies)
    caps, cap_geom, cap_names = [], [], []
    plane_geom = None
    for g in range(m.ngeom):
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue
        b = int(m.geom_bodyid[g])
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and b == 0:
            plane_geom = g
            continue
        if b not in chain_set:
            continue
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            raise ValueError(f"path: collision geom {m.geom(g).name!r} must be a capsule")
        k, T_frame_body = frame_and_offset(b)
        T_frame_geom = T_frame_body @ _T(m.geom_pos[g], m.geom_quat[g])
        r, half = m.geom_size[g, 0], m.geom_size[g, 1]
        a = T_frame_geom @ np.array([0, 0, -half, 1.0])
        bb = T_frame_geom @ np.array([0, 0, half, 1.0])
        caps.append((k, a[:3], bb[:3], r))
        cap_geom.append(g)
        cap_names.append(m.geom(g).name)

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
        T_R_plane = T_R_W @ _world_T(m, d, "geom", plane_geom)
        n_R = T_R_plane[:3, 2]
        offset = float(n_R @ T_R_plane[:3, 3])
    else:
        n_R, offset = np.array([0.0, 0.0, 1.0]), -1e6

    # Capsule endpoints are stored per chain frame; frames come from the chain itself.
    cap_frame = np.array([c[0] for c in caps], dtype=np.int32)

    # ---- camera: MuJoCo camera (looks along -z, y up) -> OpenCV optical frame.
    T_W_Cmj = _world_T(m, d, "cam", cam_id)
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
        # centres, y down), as its renderer draws it (checked in tests/test_render.py).
        fx_l, fy_l, px_l, py_l = m.cam_intrinsic[cam_id]
        K = np.array(
            [
                [fx_l * W / sx, 0, W / 2 - 0.5 - px_l * W / sx],
                [0, fy_l * H / sy, H / 2 - 0.5 - py_l * H / sy],
                [0, 0, 1.0],
            ]
        )

    # ---- model points (ADD, Eq. 1) and the gripper keypoints, in the tool frame E.
    T_W_E = _world_T(m, d, "site", site_id)
    T_E_W = np.linalg.inv(T_W_E)
    ee_body = joint_bodies[-1]
    boxes = []
    for g in range(m.ngeom):
        if (
            m.geom_bodyid[g] == ee_body
            and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
            and m.geom_group[g] == 1
        ):
            boxes.append((T_E_W @ _world_T(m, d, "geom", g), m.geom_size[g].copy()))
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
        q_home=a(Q_HOME),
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
        mj_model=m,
    )
