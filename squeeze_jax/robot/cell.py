"""A robot cell from one YAML file: the arm's MJCF plus what differs in the user's cell.

``load_cell(FILE)`` reads the cell file, loads the MJCF it names with ``mujoco.MjSpec``,
overrides in memory (the MJCF on disk is never edited) the camera's pose, intrinsics and
resolution, the end-effector site, the ArUco target's size and pose on the tool and the
home configuration, compiles it, and returns a ``Cell``: the ``Scene`` with the cell's
episode box, data-generation box and action step sizes beside it. The schema is in
``docs/cell.md``; the shipped cells live in ``cells/``.

No silent wrong cell: every field is typed and ranged before anything is compiled
(``squeeze_jax.core.schema``: a bool is not a number, ``[480, 640]`` is checked against the
intrinsics, a key nobody reads is refused at every level), lengths that look like
millimetres and angles that look like degrees are refused with a unit hint, intrinsics
must be plausible for the resolution (``schema.intrinsics_problem``), and ``check_cell``
refuses a camera that does not really see the gripper and the marker (inside the image,
20 px or more across, 5 cm to 20 m away) or a box IK does not reach. Each refusal is a
``CellError`` whose message starts with the file and the field: ``ur5e.yaml: camera.pose:``.

Units are those of the rest of the library: metres, radians, pixels. A pose is
``[x, y, z, rx, ry, rz]`` with ``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` (``sj.PoseRanges``'s
pose6, scipy's ``from_euler("xyz")``). The camera pose is that of its optical frame
(OpenCV: x right, y down, z forward) in the robot base frame R.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import math
import threading
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.core.schema import Fields, SchemaError, intrinsics_problem, load_yaml
from squeeze_jax.robot.sampling import PoseRanges
from squeeze_jax.robot.scene import Scene, base_world_T, load_scene, world_T

__all__ = ["Cell", "CellError", "load_cell", "cell_from_dict", "check_cell", "shipped_cells"]

_TOP = (("mjcf", "camera", "ranges"), ("name", "description", "site", "target", "home", "steps"))
_CAMERA = (("pose", "intrinsics", "resolution"), ("name",))
_TARGET = ((), ("type", "dictionary", "id", "size", "pose", "site"))
_RANGES = (("episode", "data"), ())
_BOX = (("low", "high"), ())
_STEPS = ((), ("t", "r"))
# Plausibility of lengths and angles (metres, radians): beyond these a value is in another
# unit, and the message says which one it looks like.
MAX_CAMERA_DISTANCE = 10.0  # m, camera from the robot base (a cell is a room, not a hall)
MAX_TARGET_OFFSET = 1.0  # m, marker frame from the tool frame (the plate is on the tool)
MAX_BOX_POSITION = 10.0  # m, a box bound from the base
MARKER_SIDE = (0.005, 2.0)  # m
MAX_ANGLE = 2 * math.pi  # rad; 90 (degrees) is not an angle in radians
MAX_STEP = (0.2, 0.5)  # m, rad: one action
# What "the camera sees it" means in check_cell: every point inside the image (10 px in),
# at a distance a camera resolves, and large enough in the image for an estimator.
MIN_APPARENT_PX = 20.0  # px across: an ArUco 4x4 marker is 6 cells, ~3 px a cell
VIEW_DEPTH = (0.05, 20.0)  # m, camera to gripper / marker
# A value this close to the MJCF's is not an override, so the scene stays bit for bit
# (MuJoCo stores intrinsics in float32: 1e-3 px).
_SAME = 1e-9  # m, rad
_SAME_PX = 1e-3
_HERE = Path(__file__).resolve().parents[1]  # the package folder


class CellError(SchemaError):
    """A cell file that cannot be used; the message names the file and the field
    (a ``SchemaError``, so a ``ValueError``)."""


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


def _mapping(f: Fields, field: str, v, keys, *, optional: bool = False) -> dict:
    """A mapping with the ``keys = (required, optional)`` of its level; an optional
    mapping may be absent or null (``{}``)."""
    if optional and v is None:
        return {}
    return f.mapping(field, v, required=keys[0], optional=keys[1])


def _angles(f: Fields, field: str, a: np.ndarray) -> None:
    if np.any(np.abs(a) > MAX_ANGLE):
        raise f.fail(
            field,
            f"angles {np.round(a, 4).tolist()} are beyond 2 pi: they look like degrees; "
            "angles are radians",
        )


def _pose(f: Fields, field: str, v, *, max_dist: float, of: str) -> np.ndarray:
    """A pose6 ``[x, y, z, rx, ry, rz]`` (m, rad) as a 4x4 transform (float64); its
    position at most ``max_dist`` metres from the frame it is given in (``of``)."""
    p = f.numbers(field, v, 6, what="6 numbers [x, y, z, rx, ry, rz] (m, rad)")
    _angles(f, field, p[3:])
    dist = float(np.linalg.norm(p[:3]))
    if dist > max_dist:
        raise f.fail(
            field,
            f"the position {p[:3].tolist()} is {dist:.4g} m from {of} (at most {max_dist:g} m "
            "is plausible); lengths are metres: millimetres or centimetres?",
        )
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", p[3:]).as_matrix()
    T[:3, 3] = p[:3]
    return T


def _box(f: Fields, field: str, v) -> PoseRanges:
    """A box ``{low: pose6, high: pose6}`` of tool poses in the base (m, rad)."""
    v = _mapping(f, field, v, _BOX)
    ends = {}
    for k in ("low", "high"):
        a = f.numbers(f"{field}.{k}", v[k], 6, what="6 numbers [x, y, z, rx, ry, rz] (m, rad)")
        _angles(f, f"{field}.{k}", a[3:])
        if np.any(np.abs(a[:3]) > MAX_BOX_POSITION):
            raise f.fail(
                f"{field}.{k}",
                f"positions {a[:3].tolist()} beyond {MAX_BOX_POSITION:g} m of the base; "
                "lengths are metres: millimetres or centimetres?",
            )
        ends[k] = a
    lo, hi = ends["low"], ends["high"]
    if np.any(hi < lo):
        i = int(np.argmax(hi < lo))
        raise f.fail(
            field,
            f"low {lo.tolist()} must be <= high {hi.tolist()} (entry {i}: low and high swapped?)",
        )
    return PoseRanges(tuple(float(x) for x in lo), tuple(float(x) for x in hi))


@dataclasses.dataclass(frozen=True)
class _Parsed:
    """A cell file's fields, typed and ranged (nothing read from the MJCF yet)."""

    name: str | None
    mjcf: Path
    site: str
    camera_name: str | None
    T_R_C: np.ndarray  # (4, 4) optical frame in the base
    intrinsics: tuple[float, float, float, float]  # fx, fy, cx, cy (px)
    resolution: tuple[int, int]  # W, H (px)
    target_given: bool
    target_site: str
    target_size: float | None  # m
    T_E_M: np.ndarray | None  # (4, 4) marker in the tool frame
    home: np.ndarray | None  # (n,) rad (m for a slide)
    episode: PoseRanges
    data: PoseRanges
    step_t: float | None
    step_r: float | None


def _parse(spec, base_dir: Path, where: str) -> _Parsed:
    """Every field of a cell file typed, ranged and in its unit, or a ``CellError``."""
    f = Fields(where, CellError)
    if not isinstance(spec, dict):
        raise CellError(f"{where}: a cell file is a mapping of keys, got {type(spec).__name__}")
    spec = _mapping(f, "", spec, _TOP)
    name = spec.get("name")
    name = None if name is None else f.string("name", name)
    if spec.get("description") is not None:
        f.string("description", spec["description"], what="a text")
    rel = f.string("mjcf", spec["mjcf"], what="the path of an MJCF (or URDF) file")
    mjcf = Path(base_dir) / rel
    if not mjcf.is_file():
        raise f.fail("mjcf", f"no such file {mjcf}")
    site = spec.get("site")
    site = "tool_frame" if site is None else f.string("site", site)

    cam = _mapping(f, "camera", spec["camera"], _CAMERA)
    cam_name = cam.get("name")
    cam_name = None if cam_name is None else f.string("camera.name", cam_name)
    T_R_C = _pose(f, "camera.pose", cam["pose"], max_dist=MAX_CAMERA_DISTANCE, of="the robot base")
    fx, fy, cx, cy = (
        float(x)
        for x in f.numbers(
            "camera.intrinsics", cam["intrinsics"], 4, what="[fx, fy, cx, cy] in pixels"
        )
    )
    W, H = (
        int(x)
        for x in f.numbers(
            "camera.resolution",
            cam["resolution"],
            2,
            lo=16,
            hi=8192,
            integers=True,
            what="[width, height] in pixels, two integers",
        )
    )
    problem = intrinsics_problem(fx, fy, cx, cy, W, H)
    if problem is not None:
        # Either field can be the wrong one; name the resolution when the intrinsics fit
        # the image turned by 90 degrees ([height, width]), else the intrinsics.
        swapped = intrinsics_problem(fx, fy, cx, cy, H, W) is None
        field = "camera.resolution" if swapped else "camera.intrinsics"
        if intrinsics_problem(fx, cx, fy, cy, W, H) is None:  # read as [fx, cx, fy, cy]
            problem += "; they fit as [fx, cx, fy, cy]: K's entries row by row?"
        raise f.fail(
            field,
            f"{problem} (camera.intrinsics [fx, fy, cx, cy] = {[fx, fy, cx, cy]}, "
            f"camera.resolution [width, height] = {[W, H]})",
        )

    target = _mapping(f, "target", spec.get("target"), _TARGET, optional=True)
    target = {k: v for k, v in target.items() if v is not None}
    if "type" in target:
        f.string("target.type", target["type"], choices=("aruco",))
    if "dictionary" in target and target["dictionary"] != "DICT_4X4_50":
        f.string("target.dictionary", target["dictionary"])
        raise f.fail(
            "target.dictionary",
            f"the renderer draws and the detectors read DICT_4X4_50; got "
            f"{target['dictionary']!r} (other dictionaries are not supported yet)",
        )
    if "id" in target and f.integer("target.id", target["id"], lo=0) != 1:
        raise f.fail(
            "target.id", f"the renderer draws and the detectors read id 1, got {target['id']}"
        )
    tsite = f.string("target.site", target["site"]) if "site" in target else "marker"
    size = None
    if "size" in target:
        size = f.number(
            "target.size",
            target["size"],
            lo=MARKER_SIDE[0],
            hi=MARKER_SIDE[1],
            unit="m, the marker's side",
            hint="lengths are metres: millimetres or centimetres?",
        )
    T_E_M = None
    if "pose" in target:
        T_E_M = _pose(
            f, "target.pose", target["pose"], max_dist=MAX_TARGET_OFFSET, of="the tool frame"
        )

    home = spec.get("home")
    if home is not None:
        if not isinstance(home, list | tuple):
            raise f.fail("home", f"one joint angle (rad) per joint, got {home!r}")
        home = f.numbers("home", home, len(home), what="one joint angle (rad) per joint")

    ranges = _mapping(f, "ranges", spec["ranges"], _RANGES)
    episode = _box(f, "ranges.episode", ranges["episode"])
    data = _box(f, "ranges.data", ranges["data"])

    steps = _mapping(f, "steps", spec.get("steps"), _STEPS, optional=True)
    step = {}
    for k, hi, unit, other in (
        ("t", MAX_STEP[0], "m", "millimetres"),
        ("r", MAX_STEP[1], "rad", "degrees"),
    ):
        if steps.get(k) is not None:
            step[k] = f.number(
                f"steps.{k}",
                steps[k],
                lo=0.0,
                hi=hi,
                lo_open=True,
                unit=unit,
                hint=f"one action's step, in {unit}: {other}?",
            )
    return _Parsed(
        name,
        mjcf,
        site,
        cam_name,
        T_R_C,
        (fx, fy, cx, cy),
        (W, H),
        bool(target),
        tsite,
        size,
        T_E_M,
        home,
        episode,
        data,
        step.get("t"),
        step.get("r"),
    )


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

    ``check`` runs ``check_cell`` (IK on 256 poses of the episode box; the first cell of
    an arm compiles the check, seconds, later ones reuse it). A shipped cell may be named
    without its folder (``load_cell("ur5e")``). Cells are cached by content: the cell
    file's bytes and those of the MJCF and every file it names (``<include>``, meshes,
    textures), so an edited MJCF gives the new scene in the same process.
    """
    p = Path(path)
    if not p.exists() and p.suffix == "" and str(path) in shipped_cells():
        p = shipped_cells()[str(path)]
    if not p.exists():
        have = ", ".join(shipped_cells()) or "none"
        raise CellError(f"{path}: no such cell file (shipped cells: {have})")
    where = str(p)
    before = _file_digest([p])
    spec = load_yaml(p, where=where, error=CellError)
    files = [p, *_model_files(p.parent, spec)]
    key = (str(p.resolve()), before, _file_digest(files[1:]), bool(check), jnp.dtype(dtype).name)
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    cell = cell_from_dict(
        spec, base_dir=p.parent, where=where, check=check, dtype=jnp.dtype(dtype), path=p
    )
    # Kept only if nothing changed while it was built (else the key would lie).
    if _file_digest([p]) == before and _file_digest(files[1:]) == key[2]:
        with _CACHE_LOCK:
            _CACHE[key] = cell
            while len(_CACHE) > _CACHE_SIZE:
                _CACHE.popitem(last=False)
    return cell


_CACHE: collections.OrderedDict = collections.OrderedDict()
_CACHE_SIZE = 8
_CACHE_LOCK = threading.Lock()


def _file_digest(paths) -> str:
    """SHA-256 of the files' names and bytes (a missing file counts as its name only)."""
    h = hashlib.sha256()
    for p in paths:
        h.update(str(p).encode() + b"\0")
        try:
            h.update(Path(p).read_bytes())
        except OSError:
            h.update(b"<unreadable>")
        h.update(b"\0")
    return h.hexdigest()


def _model_files(base_dir: Path, spec, limit: int = 4096) -> list[Path]:
    """The MJCF a cell file names and every file it reads: ``<include file=...>``
    (recursively) and every ``file*=`` attribute (meshes, textures, height fields, skins),
    looked up beside the MJCF, beside the including file and in the compiler's
    ``meshdir``/``texturedir``/``assetdir``; a name found in several of them counts
    each (a superset of what MuJoCo reads is a safe cache key). Sorted; [] when the cell
    names no MJCF (``cell_from_dict`` refuses that)."""
    import xml.etree.ElementTree as ET

    rel = spec.get("mjcf") if isinstance(spec, dict) else None
    if not isinstance(rel, str) or not rel:
        return []
    main = Path(base_dir) / rel
    xml_files, names, dirs = [], set(), {main.parent}
    todo, seen = [main], set()
    while todo and len(seen) < limit:
        p = todo.pop()
        rp = p.resolve()
        if rp in seen or not p.is_file():
            continue
        seen.add(rp)
        xml_files.append(p)
        dirs.add(p.parent)
        try:
            root = ET.parse(p).getroot()
        except (ET.ParseError, OSError, ValueError):
            continue  # MuJoCo reports it when it compiles
        for el in root.iter():
            if el.tag == "compiler":
                for a in ("meshdir", "texturedir", "assetdir"):
                    if el.get(a):
                        dirs.add(main.parent / el.get(a))
            for a, v in el.attrib.items():
                if not a.startswith("file") or not v:
                    continue
                if el.tag == "include":
                    todo += [main.parent / v, p.parent / v]
                else:
                    names.add(v)
    assets = {d / n for d in dirs for n in names if (d / n).is_file()}
    return sorted(set(xml_files) | assets, key=str)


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
    ``base_dir``; ``where`` names the source in error messages). Every field is checked
    (``docs/cell.md``'s schema) before MuJoCo compiles anything."""
    c = _parse(spec, Path(base_dir), where)
    mjcf = c.mjcf
    try:
        ms = mujoco.MjSpec.from_file(str(mjcf))
        m0 = ms.compile()
    except Exception as e:  # MuJoCo's compiler errors
        raise _err(where, "mjcf", f"MuJoCo could not compile {mjcf} ({e})") from e
    site = c.site
    if mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, site) < 0:
        names = [m0.site(i).name for i in range(m0.nsite)]
        raise _err(where, "site", f"no site {site!r} in {mjcf.name} (sites: {names})")
    cams = [m0.camera(i).name for i in range(m0.ncam)]
    cam_name = c.camera_name if c.camera_name is not None else (cams[0] if len(cams) == 1 else None)
    if cam_name is None or cam_name not in cams:
        raise _err(where, "camera.name", f"no camera {cam_name!r} in {mjcf.name} (cameras: {cams})")
    tsite = c.target_site
    if c.target_given and mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, tsite) < 0:
        raise _err(where, "target.site", f"no site {tsite!r} in {mjcf.name}")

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
    home = c.home
    if home is not None:
        _check_home(where, home, s0)
    d0 = mujoco.MjData(m0)
    d0.qpos[:] = 0.0
    mujoco.mj_kinematics(m0, d0)
    mujoco.mj_camlight(m0, d0)

    changed = False
    # ---- camera: pose of the optical frame in R, intrinsics, resolution.
    T_R_C = c.T_R_C
    fx, fy, cx, cy = c.intrinsics
    W, H = c.resolution
    from squeeze_jax.robot.scene import camera_numpy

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
    if c.target_size is not None or c.T_E_M is not None:
        t_id = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, tsite)
        e_id = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, site)
        body = int(m0.site_bodyid[t_id])
        T_W_B = world_T(m0, d0, "body", body)
        T_W_E = world_T(m0, d0, "site", e_id)
        T_B_M0 = np.linalg.inv(T_W_B) @ world_T(m0, d0, "site", t_id)
        T_B_M = T_B_M0
        if c.T_E_M is not None:
            T_B_M = np.linalg.inv(T_W_B) @ T_W_E @ c.T_E_M
        side0 = float(s0.marker_side)
        side = side0 if c.target_size is None else c.target_size
        if np.abs(T_B_M - T_B_M0).max() > _SAME or abs(side - side0) > _SAME:
            scale = side / side0
            for g in range(m0.ngeom):
                if m0.geom_bodyid[g] != body:
                    continue
                gs = ms.geom(m0.geom(g).name) if m0.geom(g).name else None
                if gs is None:
                    raise _err(where, "target", "the plate's geoms must be named")
                T_W_g0 = world_T(m0, d0, "geom", g)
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
    try:
        scene = load_scene(
            mjcf, mj_model=m, site=site, camera=cam_name, target=tsite, q_home=home, dtype=dtype
        )
    except ValueError as e:
        field = "home" if str(e).startswith("q_home") else "mjcf"
        raise _err(where, field, str(e).removeprefix("q_home: ")) from e
    cell = Cell(
        c.name if c.name is not None else Path(where).stem,
        scene,
        c.episode,
        c.data,
        c.step_t,
        c.step_r,
        path,
        spec,
    )
    if check:
        cell = dataclasses.replace(cell, checks=check_cell(cell, where=where))
    return cell


def _check_home(where: str, home: np.ndarray, s0: Scene) -> None:
    """``home``: one value per joint, hinges in radians (not degrees)."""
    n = s0.n_joints
    if home.shape != (n,):
        raise _err(
            where,
            "home",
            f"{n} joint angles (rad), one per joint {list(s0.joint_names)}, got {len(home)}",
        )
    types = s0.joint_types or ("hinge",) * n
    hinge = np.array([t == "hinge" for t in types])
    if np.any(np.abs(home[hinge]) > MAX_ANGLE):
        raise _err(
            where,
            "home",
            f"{np.round(home, 4).tolist()}: hinge angles beyond 2 pi look like degrees; "
            "joint angles are radians",
        )


# --------------------------------------------------------------------------- checks


def _marker_corners_M(side):
    """(4, 3) corners of the marker's black square in its frame M (m)."""
    h = side / 2
    return jnp.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def _seen(sc: Scene, T_C_X, points_X, margin_px):
    """(...,) bool, (...,) px, (...,) m: every point inside the image ``margin_px`` in, at
    a depth in ``VIEW_DEPTH``, and the points spanning ``MIN_APPARENT_PX`` or more (their
    larger extent in pixels); the extent and the median depth."""
    from squeeze_jax.robot import camera

    uv, z = camera.project_unchecked(sc.K, T_C_X, points_X)
    inside = jnp.all(camera.in_image(uv, z, sc.image_size, margin_px), -1)
    near = jnp.all((z >= VIEW_DEPTH[0]) & (z <= VIEW_DEPTH[1]), -1)
    extent = jnp.max(jnp.max(uv, -2) - jnp.min(uv, -2), -1)
    return inside & near & (extent >= MIN_APPARENT_PX), extent, jnp.median(z, -1)


@jax.jit
def _check_poses(sc: Scene, p6, margin_px):
    """The per-pose measures of ``check_cell`` for pose6 samples ``p6`` (n, 6); one
    compilation per scene structure (the scene is an argument, not a closure)."""
    from squeeze_jax.core import se3
    from squeeze_jax.robot import kinematics, validity

    n = p6.shape[0]
    T_R_E = se3.from_pose6_unchecked(p6)
    T_C_E = sc.T_C_R @ T_R_E
    view = validity.in_view_unchecked(sc, T_R_E, margin_px)
    grip, grip_px, grip_z = _seen(sc, T_C_E, sc.keypoints_E, margin_px)
    T_C_M = T_C_E @ se3.inverse_unchecked(sc.T_6_E) @ sc.T_6_M
    corners = _marker_corners_M(sc.marker_side).astype(sc.K.dtype)
    mark, mark_px, mark_z = _seen(sc, T_C_M, corners, margin_px)
    res = kinematics.ik_unchecked(sc, jnp.broadcast_to(sc.q_home, (n, sc.n_joints)), T_R_E, 30)
    v = validity.validity_unchecked(sc, res.q, 0.0, margin_px)
    return dict(
        in_view=view,
        gripper_seen=grip,
        gripper_px=grip_px,
        gripper_m=grip_z,
        marker_seen=mark,
        marker_px=mark_px,
        marker_m=mark_z,
        reachable=res.ok,
        valid=res.ok & v.valid & grip,
    )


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
    cell, not of a run). The camera *sees* the gripper at a pose when its 9 keypoints
    project inside the image (10 px in), lie 5 cm to 20 m in front of the camera and span
    20 px or more (``MIN_APPARENT_PX``; a gripper 1000 m away projects inside the image
    as a dot, which the env's ``in_view`` alone would count); the same for the marker's
    4 corners. Returned (shares of the ``n`` poses, medians over them):

    - ``in_view``: the env's test at reset (keypoints inside the image);
    - ``gripper_seen``, ``marker_seen``; ``gripper_px``, ``marker_px`` (px across) and
      ``gripper_m``, ``marker_m`` (m from the camera);
    - ``reachable``: IK reaches the pose from home (30 iterations, 0.1 mm, 0.05°);
    - ``valid``: reachable, collision free, in view and seen.

    Raises a ``CellError`` naming ``ranges.episode`` if fewer than ``min_reach`` are
    reachable, ``camera.pose`` if the gripper is seen at fewer than ``min_view``, and
    ``target.pose`` (``target`` if the file gives no pose) if the marker is.
    """
    from squeeze_jax.robot.sampling import sample_pose6

    sc = cell.scene
    if sc.kinematics == "chain":
        sc = sc.replace(mj_model=None)  # the chain needs no MjModel: one compile per arm
    p6 = sample_pose6(jax.random.PRNGKey(seed), (n,), cell.ranges, sc.q_low.dtype)
    m = {k: np.asarray(v) for k, v in _check_poses(sc, p6, 10.0).items()}
    out = {"n": n}
    for k in ("in_view", "gripper_seen", "marker_seen", "reachable", "valid"):
        out[k] = float(np.mean(m[k]))
    for k in ("gripper_px", "marker_px", "gripper_m", "marker_m"):
        out[k] = round(float(np.median(m[k])), 3)
    reach, valid = out["reachable"], out["valid"]
    if reach < min_reach:
        raise _err(
            where,
            "ranges.episode",
            f"IK from home reaches {100 * reach:.0f} % of "
            f"the box's poses (need >= {100 * min_reach:.0f} %); shrink the box, move "
            "it into the arm's reach, or change home",
        )
    for what, field in (
        ("gripper", "camera.pose"),
        ("marker", "target.pose" if _target_pose_given(cell.spec) else "target"),
    ):
        share = out[f"{what}_seen"]
        if share >= min_view:
            continue
        px, dist = out[f"{what}_px"], out[f"{what}_m"]
        hint = (
            "; is camera.pose or target.pose in millimetres?"
            if dist > VIEW_DEPTH[1] or px < MIN_APPARENT_PX
            else "; point the camera at the box or move the box"
        )
        raise _err(
            where,
            field,
            f"the camera sees the {what} at {100 * share:.0f} % of the episode box's poses "
            f"(need >= {100 * min_view:.0f} %: inside the image, {VIEW_DEPTH[0]:g} to "
            f"{VIEW_DEPTH[1]:g} m away, >= {MIN_APPARENT_PX:g} px across); its median "
            f"distance is {dist:.4g} m and its median size {px:.3g} px{hint}",
        )
    if valid < 0.05:
        raise _err(
            where,
            "ranges.episode",
            f"only {100 * valid:.1f} % of the box's poses "
            "are reachable, collision free and in view",
        )
    return out


def _target_pose_given(spec) -> bool:
    t = spec.get("target") if isinstance(spec, dict) else None
    return isinstance(t, dict) and t.get("pose") is not None
