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

This module builds the cell (the MJCF edits, the scene) and caches it by the content of
its files; the file's schema is parsed in ``robot.cell_file`` (``Cell``, ``CellError``)
and the compiled cell checked in ``robot.cell_check`` (``check_cell``).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import threading
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np

from squeeze_jax.core.schema import load_yaml
from squeeze_jax.robot.cell_check import check_cell
from squeeze_jax.robot.cell_file import MAX_ANGLE, Cell, CellError, cell_error, parse_cell
from squeeze_jax.robot.scene import Scene, base_world_T, load_scene, world_T

__all__ = ["Cell", "CellError", "load_cell", "cell_from_dict", "check_cell", "shipped_cells"]

# A value this close to the MJCF's is not an override, so the scene stays bit for bit
# (MuJoCo stores intrinsics in float32: 1e-3 px).
_SAME = 1e-9  # m, rad
_SAME_PX = 1e-3
_HERE = Path(__file__).resolve().parents[1]  # the package folder


def shipped_cells() -> dict[str, Path]:
    """The cell files shipped in ``cells/``, by name."""
    for base in (_HERE.parent / "cells", _HERE / "cells"):
        if base.is_dir():
            return {p.stem: p for p in sorted(base.glob("*.yaml"))}
    return {}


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
    c = parse_cell(spec, Path(base_dir), where)
    mjcf = c.mjcf
    try:
        ms = mujoco.MjSpec.from_file(str(mjcf))
        m0 = ms.compile()
    except Exception as e:  # MuJoCo's compiler errors
        raise cell_error(where, "mjcf", f"MuJoCo could not compile {mjcf} ({e})") from e
    site = c.site
    if mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, site) < 0:
        names = [m0.site(i).name for i in range(m0.nsite)]
        raise cell_error(where, "site", f"no site {site!r} in {mjcf.name} (sites: {names})")
    cams = [m0.camera(i).name for i in range(m0.ncam)]
    cam_name = c.camera_name if c.camera_name is not None else (cams[0] if len(cams) == 1 else None)
    if cam_name is None or cam_name not in cams:
        raise cell_error(
            where, "camera.name", f"no camera {cam_name!r} in {mjcf.name} (cameras: {cams})"
        )
    tsite = c.target_site
    if c.target_given and mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_SITE, tsite) < 0:
        raise cell_error(where, "target.site", f"no site {tsite!r} in {mjcf.name}")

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
        raise cell_error(where, "mjcf", str(e).removeprefix("path: ")) from e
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
            raise cell_error(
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
                    raise cell_error(where, "target", "the plate's geoms must be named")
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
            raise cell_error(
                where, "camera", f"MuJoCo could not compile the edited model ({e})"
            ) from e
    else:
        m = mujoco.MjModel.from_xml_path(str(mjcf))  # exactly what load_scene reads
    try:
        scene = load_scene(
            mjcf, mj_model=m, site=site, camera=cam_name, target=tsite, q_home=home, dtype=dtype
        )
    except ValueError as e:
        field = "home" if str(e).startswith("q_home") else "mjcf"
        raise cell_error(where, field, str(e).removeprefix("q_home: ")) from e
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
        raise cell_error(
            where,
            "home",
            f"{n} joint angles (rad), one per joint {list(s0.joint_names)}, got {len(home)}",
        )
    types = s0.joint_types or ("hinge",) * n
    hinge = np.array([t == "hinge" for t in types])
    if np.any(np.abs(home[hinge]) > MAX_ANGLE):
        raise cell_error(
            where,
            "home",
            f"{np.round(home, 4).tolist()}: hinge angles beyond 2 pi look like degrees; "
            "joint angles are radians",
        )
