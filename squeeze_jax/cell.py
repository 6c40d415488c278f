"""A robot cell from one YAML file: the arm's MJCF plus what differs in the user's cell.

``load_cell(FILE)`` reads the cell file, loads the MJCF it names with ``mujoco.MjSpec``,
overrides in memory (the MJCF on disk is never edited) the camera's pose, intrinsics and
resolution, the end-effector site, the ArUco target's size and pose on the tool and the
home configuration, compiles it, and returns a ``Cell``: the ``Scene`` with the cell's
episode box, data-generation box and action step sizes beside it. Before anything trains
it checks that every name exists, that the chain is one the compiler takes, that the
camera sees the episode box and that IK reaches it, and raises a ``CellError`` naming the
field otherwise. The schema is in ``docs/cell.md``; the shipped cells live in ``cells/``.

Units are those of the rest of the library: metres, radians, pixels. A pose is
``[x, y, z, rx, ry, rz]`` with ``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` (``sj.PoseRanges``'s
pose6, scipy's ``from_euler("xyz")``). The camera pose is that of its optical frame
(OpenCV: x right, y down, z forward) in the robot base frame R.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.sampling import PoseRanges
from squeeze_jax.scene import Scene, _world_T, base_world_T, load_scene

__all__ = ["Cell", "CellError", "load_cell", "cell_from_dict", "check_cell", "shipped_cells"]

_KEYS = {"name", "description", "mjcf", "site", "camera", "target", "home", "ranges", "steps"}
_CAMERA_KEYS = {"name", "pose", "intrinsics", "resolution"}
_TARGET_KEYS = {"type", "dictionary", "id", "size", "pose", "site"}
# A value this close to the MJCF's is not an override, so the scene stays bit for bit
# (MuJoCo stores intrinsics in float32: 1e-3 px).
_SAME = 1e-9  # m, rad
_SAME_PX = 1e-3
_HERE = Path(__file__).resolve().parent


class CellError(ValueError):
    """A cell file that cannot be used; the message names the file and the field."""


@dataclasses.dataclass(frozen=True, eq=False)
class Cell:
    """A compiled cell: the ``Scene`` and the cell's boxes and step sizes."""

    name: str
    scene: Scene
    ranges: PoseRanges  # episode box (initial poses), pose6 of E in R
    data_ranges: PoseRanges  # data-generation box (distillation, datasets)
    step_t: float | None  # action step sizes (m, rad); None: the estimator family's
    step_r: float | None
    path: Path | None  # the cell file
    spec: dict  # the file's contents as read
    checks: dict = dataclasses.field(default_factory=dict)  # what check_cell measured

    @property
    def obs_ref_rpy_R(self) -> tuple[float, float, float]:
        """Centre of the episode box's rotations: the state's reference orientation."""
        lo, hi = np.asarray(self.ranges.low), np.asarray(self.ranges.high)
        return tuple(float(v) for v in (lo[3:] + hi[3:]) / 2)


def shipped_cells() -> dict[str, Path]:
    """The cell files shipped in ``cells/``, by name."""
    for base in (_HERE.parent / "cells", _HERE / "cells"):
        if base.is_dir():
            return {p.stem: p for p in sorted(base.glob("*.yaml"))}
    return {}


# --------------------------------------------------------------------------- parsing


def _err(where: str, field: str, msg: str) -> CellError:
    return CellError(f"{where}: {field}: {msg}")


def _numbers(where, field, v, n: int, what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(where, field, f"need {what}, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise _err(where, field, f"need {what}, got {v!r}")
    return a


def _pose(where, field, v) -> np.ndarray:
    """A pose6 as a 4x4 transform (float64)."""
    p = _numbers(where, field, v, 6, "6 numbers [x, y, z, rx, ry, rz] (m, rad)")
    if np.any(np.abs(p[3:]) > 4 * np.pi):
        raise _err(where, field, f"angles {p[3:].tolist()} look like degrees; give radians")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", p[3:]).as_matrix()
    T[:3, 3] = p[:3]
    return T


def _box(where, field, v) -> PoseRanges:
    if not isinstance(v, dict) or set(v) != {"low", "high"}:
        raise _err(where, field, f"need {{low: [6 numbers], high: [6 numbers]}}, got {v!r}")
    lo = _numbers(where, f"{field}.low", v["low"], 6, "6 numbers [x, y, z, rx, ry, rz]")
    hi = _numbers(where, f"{field}.high", v["high"], 6, "6 numbers [x, y, z, rx, ry, rz]")
    if np.any(hi < lo):
        raise _err(where, field, f"low {lo.tolist()} must be <= high {hi.tolist()}")
    if np.any(np.abs(np.concatenate([lo[3:], hi[3:]])) > 4 * np.pi):
        raise _err(where, field, "rotation bounds look like degrees; give radians")
    if np.any(np.abs(np.concatenate([lo[:3], hi[:3]])) > 10):
        raise _err(where, field, "position bounds beyond 10 m: give metres")
    return PoseRanges(tuple(float(x) for x in lo), tuple(float(x) for x in hi))


def _set_pose(elem, T: np.ndarray) -> None:
    """Set an MjSpec element's pos and quat (w, x, y, z) from a 4x4 transform."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(T[:3, :3]).reshape(-1))
    elem.pos = T[:3, 3].copy()
    elem.quat = q
    elem.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT


# --------------------------------------------------------------------------- building


def load_cell(path, *, check: bool = True, dtype=jnp.float32) -> Cell:
    """Read the cell file ``path`` (YAML) and compile its scene; see the module docstring.

    ``check`` runs ``check_cell`` (a few seconds: IK on 256 poses of the episode box).
    A shipped cell may be named without its folder (``load_cell("ur5e")``).
    """
    p = Path(path)
    if not p.exists() and p.suffix == "" and str(path) in shipped_cells():
        p = shipped_cells()[str(path)]
    if not p.exists():
        have = ", ".join(shipped_cells()) or "none"
        raise CellError(f"{path}: no such cell file (shipped cells: {have})")
    return _cached(str(p.resolve()), p.stat().st_mtime_ns, check, jnp.dtype(dtype).name)


@functools.lru_cache(maxsize=8)
def _cached(path: str, mtime: int, check: bool, dtype: str) -> Cell:
    import yaml

    del mtime  # part of the cache key: an edited file is read again
    p = Path(path)
    try:
        spec = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise CellError(f"{p}: not valid YAML ({e})") from e
    return cell_from_dict(
        spec, base_dir=p.parent, where=str(p), check=check, dtype=jnp.dtype(dtype), path=p
    )


def cell_from_dict(
    spec: dict,
    *,
    base_dir: str | Path = ".",
    where: str = "cell",
    check: bool = True,
    dtype=jnp.float32,
    path: Path | None = None,
) -> Cell:
    """Build a ``Cell`` from the parsed contents of a cell file (paths relative to
    ``base_dir``; ``where`` names the source in error messages)."""
    if not isinstance(spec, dict):
        raise CellError(f"{where}: a cell file is a mapping of keys, got {type(spec).__name__}")
    unknown = set(spec) - _KEYS
    if unknown:
        raise _err(where, sorted(unknown)[0], f"unknown key (known: {sorted(_KEYS)})")
    for key in ("mjcf", "camera", "ranges"):
        if key not in spec:
            raise _err(where, key, "missing (required: mjcf, camera, ranges)")
    mjcf = Path(base_dir) / str(spec["mjcf"])
    if not mjcf.exists():
        raise _err(where, "mjcf", f"no such file {mjcf}")
    cam = spec["camera"]
    if not isinstance(cam, dict):
        raise _err(where, "camera", f"a mapping with {sorted(_CAMERA_KEYS)}, got {cam!r}")
    if set(cam) - _CAMERA_KEYS:
        raise _err(where, f"camera.{sorted(set(cam) - _CAMERA_KEYS)[0]}", "unknown key")
    for key in ("pose", "intrinsics", "resolution"):
        if key not in cam:
            raise _err(where, f"camera.{key}", "missing (required: pose, intrinsics, resolution)")
    ranges = spec["ranges"]
    if not isinstance(ranges, dict) or set(ranges) != {"episode", "data"}:
        raise _err(where, "ranges", "need the two boxes ranges.episode and ranges.data")
    episode = _box(where, "ranges.episode", ranges["episode"])
    data = _box(where, "ranges.data", ranges["data"])
    steps = spec.get("steps") or {}
    if not isinstance(steps, dict) or set(steps) - {"t", "r"}:
        raise _err(where, "steps", f"need {{t: metres, r: radians}}, got {steps!r}")
    step_t = steps.get("t")
    step_r = steps.get("r")
    for k, v, hi in (("t", step_t, 0.2), ("r", step_r, 0.5)):
        if v is not None and not (isinstance(v, int | float) and 0 < v <= hi):
            raise _err(where, f"steps.{k}", f"a number in (0, {hi}] (m or rad), got {v!r}")

    try:
        ms = mujoco.MjSpec.from_file(str(mjcf))
        m0 = ms.compile()
    except Exception as e:  # MuJoCo's compiler errors
        raise _err(where, "mjcf", f"MuJoCo could not compile {mjcf} ({e})") from e
    site = str(spec.get("site", "tool_frame"))
    if mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, site) < 0:
        names = [m0.site(i).name for i in range(m0.nsite)]
        raise _err(where, "site", f"no site {site!r} in {mjcf.name} (sites: {names})")
    cams = [m0.camera(i).name for i in range(m0.ncam)]
    cam_name = cam.get("name", cams[0] if len(cams) == 1 else None)
    if cam_name is None or cam_name not in cams:
        raise _err(where, "camera.name", f"no camera {cam_name!r} in {mjcf.name} (cameras: {cams})")
    target = spec.get("target") or {}
    if not isinstance(target, dict) or set(target) - _TARGET_KEYS:
        raise _err(where, "target", f"a mapping with keys among {sorted(_TARGET_KEYS)}")
    tsite = str(target.get("site", "marker"))
    if target and mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, tsite) < 0:
        raise _err(where, "target.site", f"no site {tsite!r} in {mjcf.name}")
    if target.get("type", "aruco") != "aruco":
        raise _err(
            where, "target.type", f"only 'aruco' is rendered and detected, got {target['type']!r}"
        )
    if target.get("dictionary", "DICT_4X4_50") != "DICT_4X4_50" or target.get("id", 1) != 1:
        raise _err(
            where,
            "target.dictionary",
            "the renderer draws and the detectors read "
            "DICT_4X4_50 id 1; other dictionaries are not supported yet",
        )

    # Chain errors (free or ball joints, unknown geoms) surface here, naming the joint.
    try:
        s0 = load_scene(
            mjcf,
            mj_model=m0,
            site=site,
            camera=cam_name,
            target=tsite,
            n_points=8,
            dtype=jnp.float64 if dtype == jnp.float64 else jnp.float32,
        )
    except ValueError as e:
        raise _err(where, "mjcf", str(e).removeprefix("path: ")) from e
    d0 = mujoco.MjData(m0)
    d0.qpos[:] = 0.0
    mujoco.mj_kinematics(m0, d0)
    mujoco.mj_camlight(m0, d0)

    changed = False
    # ---- camera: pose of the optical frame in R, intrinsics, resolution.
    T_R_C = _pose(where, "camera.pose", cam["pose"])
    fx, fy, cx, cy = _numbers(
        where, "camera.intrinsics", cam["intrinsics"], 4, "[fx, fy, cx, cy] in pixels"
    )
    W, H = (
        int(v)
        for v in _numbers(
            where, "camera.resolution", cam["resolution"], 2, "[width, height] in pixels"
        )
    )
    if not (16 <= W <= 8192 and 16 <= H <= 8192) or list(cam["resolution"]) != [W, H]:
        raise _err(
            where, "camera.resolution", f"two integers in [16, 8192], got {cam['resolution']!r}"
        )
    if not (fx > 0 and fy > 0 and 0 <= cx <= W and 0 <= cy <= H):
        raise _err(
            where,
            "camera.intrinsics",
            f"fx, fy > 0 and the principal point inside the {W}x{H} image, got {[fx, fy, cx, cy]}",
        )
    from squeeze_jax.scene import camera_numpy

    T_W_R = base_world_T(m0, site)
    T_C_R0, K0, size0 = camera_numpy(m0, d0, m0.camera(cam_name).id, np.linalg.inv(T_W_R))
    T_R_C0 = np.linalg.inv(T_C_R0)
    mc = ms.camera(cam_name)
    if np.abs(T_R_C - T_R_C0).max() > _SAME:
        if mc.parent.name not in ("", "world") and mc.parent != ms.worldbody:
            raise _err(
                where,
                "camera.pose",
                f"camera {cam_name!r} is mounted on body "
                f"{mc.parent.name!r}; only world-fixed (eye-to-hand) cameras can be moved",
            )
        _set_pose(mc, T_W_R @ T_R_C @ np.diag([1.0, -1.0, -1.0, 1.0]))
        mc.mode = mujoco.mjtCamLight.mjCAMLIGHT_FIXED
        changed = True
    if (W, H) != tuple(size0) or np.abs(
        np.array([fx, fy, cx, cy]) - K0[[0, 1, 0, 1], [0, 1, 2, 2]]
    ).max() > _SAME_PX:
        mc.resolution = np.array([W, H], dtype=np.float64)
        mc.sensor_size = np.array([W, H], dtype=np.float64) * 1e-5  # 10 µm pixels
        mc.focal_pixel = np.array([fx, fy], dtype=np.float64)
        mc.focal_length = np.zeros(2)
        mc.principal_pixel = np.array([W / 2 - 0.5 - cx, H / 2 - 0.5 - cy], dtype=np.float64)
        mc.principal_length = np.zeros(2)
        ms.visual.global_.offwidth = max(int(ms.visual.global_.offwidth), W)
        ms.visual.global_.offheight = max(int(ms.visual.global_.offheight), H)
        changed = True

    # ---- target: the ArUco plate's side and pose on the tool.
    if "size" in target or "pose" in target:
        t_id = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, tsite)
        e_id = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, site)
        body = int(m0.site_bodyid[t_id])
        T_W_B = _world_T(m0, d0, "body", body)
        T_W_E = _world_T(m0, d0, "site", e_id)
        T_B_M0 = np.linalg.inv(T_W_B) @ _world_T(m0, d0, "site", t_id)
        T_B_M = T_B_M0
        if "pose" in target:
            T_B_M = np.linalg.inv(T_W_B) @ T_W_E @ _pose(where, "target.pose", target["pose"])
        side0 = float(s0.marker_side)
        side = side0
        if "size" in target:
            side = target["size"]
            if not (isinstance(side, int | float) and 0.005 <= side <= 2.0):
                raise _err(
                    where,
                    "target.size",
                    f"the marker side in metres, in [0.005, 2], got {side!r} (mm?)",
                )
        if np.abs(T_B_M - T_B_M0).max() > _SAME or abs(side - side0) > _SAME:
            scale = side / side0
            for g in range(m0.ngeom):
                if m0.geom_bodyid[g] != body:
                    continue
                gs = ms.geom(m0.geom(g).name) if m0.geom(g).name else None
                if gs is None:
                    raise _err(where, "target", "the plate's geoms must be named")
                T_W_g0 = _world_T(m0, d0, "geom", g)
                T_M_g = np.linalg.inv(T_B_M0) @ np.linalg.inv(T_W_B) @ T_W_g0
                T_M_g[:2, 3] *= scale
                _set_pose(gs, T_B_M @ T_M_g)
                size = np.array(m0.geom_size[g], np.float64)
                size[:2] *= scale
                gs.size = size
            _set_pose(ms.site(tsite), T_B_M)
            changed = True

    if changed:
        try:
            m = ms.compile()
        except Exception as e:
            raise _err(where, "camera", f"MuJoCo could not compile the edited model ({e})") from e
    else:
        m = mujoco.MjModel.from_xml_path(str(mjcf))  # exactly what load_scene reads
    home = spec.get("home")
    if home is not None:
        home = _numbers(where, "home", home, s0.n_joints, f"{s0.n_joints} joint angles (rad)")
    try:
        scene = load_scene(
            mjcf, mj_model=m, site=site, camera=cam_name, target=tsite, q_home=home, dtype=dtype
        )
    except ValueError as e:
        field = "home" if str(e).startswith("q_home") else "mjcf"
        raise _err(where, field, str(e)) from e
    cell = Cell(
        str(spec.get("name", Path(where).stem)),
        scene,
        episode,
        data,
        None if step_t is None else float(step_t),
        None if step_r is None else float(step_r),
        path,
        spec,
    )
    if check:
        cell = dataclasses.replace(cell, checks=check_cell(cell, where=where))
    return cell


# --------------------------------------------------------------------------- checks


def check_cell(
    cell: Cell,
    *,
    n: int = 256,
    seed: int = 0,
    where: str = "cell",
    min_view: float = 0.5,
    min_reach: float = 0.9,
) -> dict:
    """Check that the camera sees the episode box and that IK reaches it.

    ``n`` poses are drawn from the episode box (a fixed ``seed``: this is a property of the
    cell, not of a run). ``in_view``: the share whose 9 gripper keypoints project inside
    the image (10 px in); ``reachable``: the share IK reaches from home (30 iterations,
    0.1 mm, 0.05°); ``valid``: reachable, collision free and in view, the env's test at
    reset. Raises a ``CellError`` naming ``camera.pose`` if fewer than ``min_view`` are in
    view and ``ranges.episode`` if fewer than ``min_reach`` are reachable.
    """
    import jax

    from squeeze_jax import kinematics, se3, validity
    from squeeze_jax.sampling import sample_pose6

    sc = cell.scene
    p6 = sample_pose6(jax.random.PRNGKey(seed), (n,), cell.ranges, sc.q_low.dtype)

    @jax.jit
    def run(p6):
        T = se3._from_pose6(p6)
        view = validity._in_view(sc, T, 10.0)
        res = kinematics._ik(sc, jnp.broadcast_to(sc.q_home, (n, sc.n_joints)), T, 30)
        v = validity._validity(sc, res.q, 0.0, 10.0)
        return view, res.ok, res.ok & v.valid

    view, reach, valid = (float(np.mean(np.asarray(x))) for x in run(p6))
    out = {"n": n, "in_view": view, "reachable": reach, "valid": valid}
    if reach < min_reach:
        raise _err(
            where,
            "ranges.episode",
            f"IK from home reaches {100 * reach:.0f} % of "
            f"the box's poses (need >= {100 * min_reach:.0f} %); shrink the box, move "
            "it into the arm's reach, or change home",
        )
    if view < min_view:
        raise _err(
            where,
            "camera.pose",
            f"the camera sees the gripper at {100 * view:.0f} % "
            f"of the episode box's poses (need >= {100 * min_view:.0f} %); point it at "
            "the box or move the box",
        )
    if valid < 0.05:
        raise _err(
            where,
            "ranges.episode",
            f"only {100 * valid:.1f} % of the box's poses "
            "are reachable, collision free and in view",
        )
    return out
