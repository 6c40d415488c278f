"""A cell file's schema: its fields typed, ranged and in their units (nothing compiled),
the ``Cell`` a cell file gives and the ``CellError`` every refusal raises.

``parse_cell`` checks every field of a cell file (``docs/cell.md``) before MuJoCo reads
anything: a bool is not a number, ``[480, 640]`` is checked against the intrinsics, a key
nobody reads is refused at every level, lengths that look like millimetres and angles that
look like degrees are refused with a unit hint, and intrinsics must be plausible for the
resolution (``schema.intrinsics_problem``). ``robot.cell`` builds the scene from the result.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.core.schema import Fields, SchemaError, intrinsics_problem
from squeeze_jax.robot.sampling import PoseRanges
from squeeze_jax.robot.scene import Scene

__all__ = [
    "MARKER_SIDE",
    "MAX_ANGLE",
    "MAX_BOX_POSITION",
    "MAX_CAMERA_DISTANCE",
    "MAX_STEP",
    "MAX_TARGET_OFFSET",
    "Cell",
    "CellError",
    "ParsedCell",
    "cell_error",
    "parse_cell",
    "target_pose_given",
]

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


def cell_error(where: str, field: str, msg: str) -> CellError:
    """A ``CellError`` naming the file (``where``) and the field."""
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
class ParsedCell:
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


def parse_cell(spec, base_dir: Path, where: str) -> ParsedCell:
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
    return ParsedCell(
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


def target_pose_given(spec) -> bool:
    """Whether the cell file's contents ``spec`` give the target's pose on the tool."""
    t = spec.get("target") if isinstance(spec, dict) else None
    return isinstance(t, dict) and t.get("pose") is not None
