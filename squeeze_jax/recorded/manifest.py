"""Dataset manifests: what a recording holds, read and checked at the boundary.

A manifest (YAML or JSON) lists the samples of a hand-eye recording::

    setup: eye_to_hand                # or eye_in_hand
    camera: {fx: ..., fy: ..., cx: ..., cy: ..., dist: [k1, k2, p1, p2, k3],   # dist optional
             resolution: [width, height]}                                     # optional
    target: {type: aruco, dictionary: DICT_APRILTAG_36h11, id: 10, size_m: 0.048}
    #   {type: charuco, dictionary: ..., squares: [cols, rows], square_m: ..., marker_m: ...}
    #   {type: chessboard, inner_corners: [cols, rows], square_m: ...}
    samples:
      - robot: {t: [x, y, z], q: [qx, qy, qz, qw]}     # base -> tool; or matrix: 4x4 rows
        image: images/0.png                           # or camera_target: {t:, q:} / matrix
        name: "0"                                     # optional, unique

Quaternions are ``[qx, qy, qz, qw]`` (scalar last, Hamilton), translations in metres,
intrinsics in pixels, image paths relative to the manifest (or absolute). Every field is
typed and checked by ``squeeze_jax.core.schema``; ``load_manifest`` raises a ``ManifestError``
naming the file and the field for: a missing key; a key nobody reads (``camera.k1``,
``camera.distortion``: the distortion would silently be zero); the wrong type (``fx: true``,
``squares: "5x7"``, ``id: "ten"``, ``dist: "0 0 0 0"``); a quaternion that is not unit; a
matrix that is not a rotation; robot or target translations that look like millimetres
(median distance above 5 m); target lengths of 2 m or more; a ChArUco marker not smaller
than its square; a name that is not a ``cv2.aruco`` dictionary or a marker id it does not
hold; a sample with both ``image`` and ``camera_target``; intrinsics implausible for
``camera.resolution`` (``schema.intrinsics_problem``). The images themselves are checked
when they are read (``targets.detect``): an unreadable one is a sample not used, with its
reason. YAML is read with ``schema.load_yaml`` (no Python tags, no alias bombs).

``from_folder`` reads the layout of ros-industrial's ``industrial_calibration`` test sets
(``cal_data.yaml``, ``poses/i.yaml`` as ``x y z qx qy qz qw``, ``images/i.png``), as in
``tests/data/charuco_eye_to_hand``; its paths must stay inside the folder.
``from_easy_handeye`` reads easy_handeye2's saved samples (``NAME.samples``: the robot and
tracking transforms of each sample, as tf looked them up). A manifest whose samples all
give ``camera_target`` needs no ``camera`` or ``target``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.core.schema import (
    Fields,
    SchemaError,
    inside,
    intrinsics_problem,
    load_yaml,
    read_text,
)

__all__ = [
    "Manifest",
    "Sample",
    "ManifestError",
    "load_manifest",
    "from_folder",
    "from_easy_handeye",
    "parse",
    "aruco_dictionary",
]

SETUPS = ("eye_to_hand", "eye_in_hand")
TARGET_TYPES = ("aruco", "charuco", "chessboard")
_MAX_T_M = 5.0  # a median robot (or target) distance beyond this is taken for millimetres
_MAX_ONE_T_M = 20.0  # one sample this far from the base (or camera) is in another unit
_MAX_LENGTH_M = 2.0  # a target side of 2 m or more is taken for millimetres
DIST_LENGTHS = (4, 5, 8, 12, 14)  # the distortion vectors OpenCV takes
_TARGET_KEYS = {
    "aruco": ("dictionary", "id", "size_m"),
    "charuco": ("dictionary", "squares", "square_m", "marker_m"),
    "chessboard": ("inner_corners", "square_m"),
}


class ManifestError(SchemaError):
    """A manifest that cannot be used; the message names the file and the field."""


@dataclasses.dataclass(frozen=True)
class Sample:
    T_R_E: np.ndarray  # (4, 4) tool in base, float64
    image: Path | None = None  # the image to detect the target in
    T_C_M: np.ndarray | None = None  # or the target already measured in the camera
    name: str = ""


@dataclasses.dataclass(frozen=True)
class Manifest:
    setup: str
    K: np.ndarray | None  # (3, 3); None if every sample gives camera_target
    dist: np.ndarray  # OpenCV's distortion vector (k1 k2 p1 p2 [k3 ...]; zeros if none)
    target: dict
    samples: tuple[Sample, ...]
    source: str = ""
    resolution: tuple[int, int] | None = None  # (width, height), if the manifest gives it
    # How the poses were written: "q" ({t, q}: quaternions) or "matrix", per role; the
    # plausibility gate's hints (quaternion order) use it.
    robot_form: str = "q"
    target_form: str = "q"


def _err(where, field, msg) -> ManifestError:
    return ManifestError(f"{where}: {field}: {msg}")


# --------------------------------------------------------------------------- fields


def _pose(F: Fields, field: str, v) -> tuple[np.ndarray, str]:
    """A 4x4 float64 transform from ``{t, q}`` (q = [qx, qy, qz, qw]) or ``{matrix}``, and
    which of the two it was ("q" or "matrix")."""
    form = "matrix" if isinstance(v, dict) and "matrix" in v else "q"
    want = "{t: [x, y, z], q: [qx, qy, qz, qw]} or {matrix: 4x4 rows}"
    if form == "matrix":
        F.mapping(field, v, required=("matrix",), what=want)
        M = F.numbers(f"{field}.matrix", v["matrix"], (4, 4), what="a 4x4 matrix of numbers")
        R = M[:3, :3]
        dev, det = np.abs(R.T @ R - np.eye(3)).max(), np.linalg.det(R)
        if dev > 1e-5 or abs(det - 1) > 1e-4:
            raise F.fail(
                f"{field}.matrix",
                f"the 3x3 block is not a rotation (|R^T R - I| = {dev:.2g}, det {det:.3f})",
            )
        if np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise F.fail(f"{field}.matrix", f"the last row must be [0, 0, 0, 1], got {M[3]}")
        return M, form
    F.mapping(field, v, required=("t", "q"), what=want)
    t = F.numbers(f"{field}.t", v["t"], 3, what="[x, y, z] in metres")
    q = F.numbers(f"{field}.q", v["q"], 4, what="[qx, qy, qz, qw]")
    if abs(np.linalg.norm(q) - 1) > 1e-3:
        raise F.fail(
            f"{field}.q",
            f"not a unit quaternion (norm {np.linalg.norm(q):.4f}); order is [qx, qy, qz, qw]",
        )
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    T[:3, 3] = t
    return T, form


def pose(where: str, field: str, v) -> np.ndarray:
    """A 4x4 float64 transform from ``{t, q}`` (q = [qx, qy, qz, qw]) or ``{matrix}``."""
    return _pose(Fields(where, ManifestError), field, v)[0]


def _length(F: Fields, field: str, v) -> float:
    return F.number(
        field,
        v,
        lo=0,
        hi=_MAX_LENGTH_M,
        lo_open=True,
        hi_open=True,
        unit="metres",
        hint="millimetres? give metres",
    )


def aruco_dictionary(F: Fields, field: str, v) -> tuple[str, int]:
    """A ``cv2.aruco`` predefined dictionary named by ``v`` (``"DICT_6X6_250"``), and the
    number of markers it holds."""
    import cv2

    names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
    if not isinstance(v, str) or v not in names:
        raise F.fail(field, f"a cv2.aruco dictionary name ({', '.join(names)}), got {v!r}")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, v))
    return v, int(d.bytesList.shape[0])


def _camera(F: Fields, c) -> tuple[np.ndarray, np.ndarray, tuple[int, int] | None]:
    F.mapping("camera", c, required=("fx", "fy", "cx", "cy"), optional=("dist", "resolution"))
    fx, fy, cx, cy = (
        F.number(f"camera.{k}", c[k], lo=0, lo_open=True, unit="pixels")
        for k in ("fx", "fy", "cx", "cy")
    )
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    dist = np.zeros(5)
    if c.get("dist") is not None:
        d = F.sequence("camera.dist", c["dist"], what="OpenCV's [k1, k2, p1, p2(, k3, ...)]")
        if len(d) not in DIST_LENGTHS:
            raise F.fail("camera.dist", f"{DIST_LENGTHS} numbers (OpenCV), got {len(d)}")
        dist = F.numbers("camera.dist", d, len(d))
    size = None
    if "resolution" in c:
        W, H = F.numbers("camera.resolution", c["resolution"], 2, lo=16, hi=65536, integers=True)
        size = (int(W), int(H))
        why = intrinsics_problem(fx, fy, cx, cy, W, H)
        if why:
            raise F.fail("camera", why)
    return K, dist, size


def _target(F: Fields, t) -> dict:
    if not isinstance(t, dict):
        raise F.fail("target", f"a mapping with type and its fields, got {t!r}")
    kind = F.string("target.type", t.get("type"), choices=TARGET_TYPES)
    need = _TARGET_KEYS[kind]
    F.mapping("target", t, required=("type", *need))
    out: dict = {"type": kind}
    n_markers = None
    if "dictionary" in t:
        out["dictionary"], n_markers = aruco_dictionary(F, "target.dictionary", t["dictionary"])
    if kind == "aruco":
        out["id"] = F.integer("target.id", t["id"], lo=0, hi=n_markers - 1)
        out["size_m"] = _length(F, "target.size_m", t["size_m"])
    elif kind == "charuco":
        cols, rows = F.numbers("target.squares", t["squares"], 2, lo=2, hi=1000, integers=True)
        out["squares"] = [int(cols), int(rows)]
        out["square_m"] = _length(F, "target.square_m", t["square_m"])
        out["marker_m"] = _length(F, "target.marker_m", t["marker_m"])
        if out["marker_m"] >= out["square_m"]:
            raise F.fail(
                "target.marker_m",
                f"the markers sit inside the squares: need marker_m < square_m "
                f"({out['square_m']}), got {out['marker_m']}",
            )
        if cols * rows // 2 > n_markers:
            raise F.fail(
                "target.squares",
                f"a {cols}x{rows} board has {cols * rows // 2} markers; "
                f"{out['dictionary']} holds {n_markers}",
            )
    else:
        cols, rows = F.numbers(
            "target.inner_corners", t["inner_corners"], 2, lo=3, hi=1000, integers=True
        )
        out["inner_corners"] = [int(cols), int(rows)]
        out["square_m"] = _length(F, "target.square_m", t["square_m"])
    return out


def _distance_check(F: Fields, field: str, T: np.ndarray, what: str, index) -> None:
    """All the translations in millimetres (their median beyond ``_MAX_T_M``), or one of
    them in another unit (beyond ``_MAX_ONE_T_M``): ``field`` is ``samples[*]...``."""
    d = np.linalg.norm(T[:, :3, 3], axis=1)
    if np.median(d) > _MAX_T_M:
        raise F.fail(
            field, f"median distance from {what} {np.median(d):.1f}: give metres, not millimetres"
        )
    if np.any(d > _MAX_ONE_T_M):
        k = int(np.argmax(d))
        raise F.fail(
            field.replace("[*]", f"[{index[k]}]"),
            f"{d[k]:.1f} from {what} (the others' median is {np.median(d):.2f}): metres, "
            "not millimetres?",
        )


def parse(data, *, base_dir: str | Path = ".", where: str = "manifest") -> Manifest:
    """A ``Manifest`` from parsed YAML/JSON (``base_dir`` for relative image paths)."""
    F = Fields(where, ManifestError)
    if not isinstance(data, dict):
        raise ManifestError(f"{where}: a mapping with setup, camera, target and samples")
    F.mapping("", data, required=("setup", "samples"), optional=("camera", "target"))
    setup = F.string("setup", data["setup"], choices=SETUPS)
    raw = F.sequence("samples", data["samples"], min_len=1, what="a list of samples")
    measured = all(isinstance(s, dict) and "camera_target" in s for s in raw)
    for k in ("camera", "target"):
        if k not in data and not measured:
            raise _err(where, k, "missing (required unless every sample gives camera_target)")
    K, dist, size = _camera(F, data["camera"]) if "camera" in data else (None, np.zeros(5), None)
    target = _target(F, data["target"]) if "target" in data else {}
    samples, forms, seen = [], {"robot": set(), "target": set()}, {}
    for i, s in enumerate(raw):
        f = f"samples[{i}]"
        F.mapping(f, s, required=("robot",), optional=("image", "camera_target", "name"))
        T_R_E, form = _pose(F, f"{f}.robot", s["robot"])
        forms["robot"].add(form)
        image = T_C_M = None
        if "image" in s and "camera_target" in s:
            raise _err(where, f, "gives both image and camera_target: keep one")
        if "image" in s:
            if not isinstance(s["image"], str) or not s["image"]:
                raise _err(where, f"{f}.image", f"a file path, got {s['image']!r}")
            image = Path(base_dir) / s["image"]
            if not image.exists():
                raise _err(where, f"{f}.image", f"no such file {image}")
        elif "camera_target" in s:
            T_C_M, form = _pose(F, f"{f}.camera_target", s["camera_target"])
            forms["target"].add(form)
        else:
            raise _err(where, f, "needs image or camera_target")
        name = s.get("name", i)
        if isinstance(name, bool) or not isinstance(name, str | int):
            raise _err(where, f"{f}.name", f"a name (text or integer), got {name!r}")
        name = str(name)
        if name in seen:
            raise _err(where, f"{f}.name", f"{name!r} is also {seen[name]}'s name")
        seen[name] = f
        samples.append(Sample(T_R_E, image, T_C_M, name))
    T_R_E = np.array([s.T_R_E for s in samples])
    _distance_check(F, "samples[*].robot.t", T_R_E, "the base", range(len(samples)))
    given = [i for i, s in enumerate(samples) if s.T_C_M is not None]
    if given:
        T_C_M = np.array([samples[i].T_C_M for i in given])
        _distance_check(F, "samples[*].camera_target.t", T_C_M, "the camera", given)
    one = lambda s: "q" if s == {"q"} else "matrix"  # noqa: E731 - mixed forms: no q hint
    return Manifest(
        setup,
        K,
        dist,
        target,
        tuple(samples),
        where,
        size,
        one(forms["robot"]),
        one(forms["target"]) if forms["target"] else "matrix",
    )


def load_manifest(path) -> Manifest:
    """Read a YAML or JSON manifest file (see the module docstring); a folder is read as
    ``from_folder``, a ``.samples`` file as ``from_easy_handeye``."""
    p = Path(path)
    if p.is_dir():
        return from_folder(p)
    if p.suffix == ".samples":
        return from_easy_handeye(p)
    if not p.exists():
        raise ManifestError(f"{p}: no such manifest")
    if p.suffix == ".json":
        try:
            data = json.loads(read_text(p, error=ManifestError))
        except json.JSONDecodeError as e:
            raise ManifestError(f"{p}: not valid JSON ({e})") from e
    else:
        data = load_yaml(p, error=ManifestError)
    return parse(data, base_dir=p.parent, where=str(p))


# --------------------------------------------------------------------------- industrial_calibration

# cal_data.yaml's keys in industrial_calibration's examples; those not read here (the
# guesses, the solver options) are accepted and ignored, any other key is refused.
_IC_KEYS = ("data", "target_finder", "intrinsics")
_IC_IGNORED = (
    "homography_threshold",
    "camera_mount_to_camera_guess",
    "target_mount_to_target_guess",
    "static_camera",
    "use_extrinsic_guesses",
    "use_opencv",
)
_IC_POSE = ("x", "y", "z", "qx", "qy", "qz", "qw")


def from_folder(folder, *, setup: str | None = None) -> Manifest:
    """Import an ``industrial_calibration`` folder: ``cal_data.yaml`` with ``data: [{image,
    pose}]``, the board in ``target_finder``, the intrinsics in ``intrinsics`` and the setup
    in ``static_camera`` (true: eye-to-hand); each pose file ``x, y, z, qx, qy, qz, qw``
    (base -> tool). Paths must stay inside the folder. ``setup`` overrides a file without
    ``static_camera`` and must agree with one that has it."""
    folder = Path(folder)
    cal = folder / "cal_data.yaml"
    if not cal.exists():
        raise ManifestError(f"{folder}: no cal_data.yaml (not an industrial_calibration folder)")
    where = str(cal)
    F = Fields(where, ManifestError)
    data = load_yaml(cal, error=ManifestError)
    if data is None:
        raise ManifestError(f"{where}: empty (need data, target_finder and intrinsics)")
    F.mapping("", data, required=_IC_KEYS, optional=_IC_IGNORED)
    if "static_camera" in data:
        from_file = (
            "eye_to_hand" if F.boolean("static_camera", data["static_camera"]) else ("eye_in_hand")
        )
        if setup is not None and setup != from_file:
            raise _err(
                where, "static_camera", f"{data['static_camera']} contradicts setup={setup!r}"
            )
        setup = from_file
    setup = setup or "eye_to_hand"
    items = F.sequence("data", data["data"], min_len=1, what="a list of {image, pose}")
    samples, T = [], []
    for i, item in enumerate(items):
        f = f"data[{i}]"
        F.mapping(f, item, required=("image", "pose"))
        image = inside(folder, item["image"], where, f"{f}.image", ManifestError)
        pose_path = inside(folder, item["pose"], where, f"{f}.pose", ManifestError)
        pw = f"{where}: {f}.pose ({item['pose']})"
        pp = load_yaml(pose_path, where=pw, error=ManifestError)
        PF = Fields(pw, ManifestError)
        PF.mapping("", pp, required=_IC_POSE, what=f"a mapping with keys {list(_IC_POSE)}")
        v = {k: PF.number(k, pp[k], unit="metres" if k in "xyz" else "") for k in _IC_POSE}
        q = np.array([v["qx"], v["qy"], v["qz"], v["qw"]])
        if abs(np.linalg.norm(q) - 1) > 1e-3:
            raise PF.fail("qx qy qz qw", f"not a unit quaternion (norm {np.linalg.norm(q):.4f})")
        robot = {"t": [v["x"], v["y"], v["z"]], "q": q.tolist()}
        T.append([v["x"], v["y"], v["z"]])
        name = Path(item["image"]).stem
        samples.append({"robot": robot, "image": str(image.relative_to(folder)), "name": name})
    T4 = np.tile(np.eye(4), (len(T), 1, 1))
    T4[:, :3, 3] = T
    _distance_check(F, "data[*].pose", T4, "the base", range(len(T)))
    tf = F.mapping(
        "target_finder",
        data["target_finder"],
        required=("type", "rows", "cols", "chessboard_dim", "aruco_marker_dim", "dictionary"),
    )
    if tf["type"] != "CharucoGridTargetFinder":
        raise _err(
            where, "target_finder.type", f"CharucoGridTargetFinder expected, got {tf['type']!r}"
        )
    square = _length(F, "target_finder.chessboard_dim", tf["chessboard_dim"])
    marker = _length(F, "target_finder.aruco_marker_dim", tf["aruco_marker_dim"])
    if marker >= square:
        raise _err(where, "target_finder.aruco_marker_dim", "must be < chessboard_dim")
    intr = F.mapping("intrinsics", data["intrinsics"], required=("fx", "fy", "cx", "cy"))
    camera = {
        k: F.number(f"intrinsics.{k}", intr[k], lo=0, lo_open=True, unit="pixels")
        for k in ("fx", "fy", "cx", "cy")
    }
    manifest = {
        "setup": setup,
        "camera": camera,
        "target": {
            "type": "charuco",
            "dictionary": _ic_dictionary(F, tf["dictionary"]),
            "squares": [
                F.integer("target_finder.cols", tf["cols"], lo=2),
                F.integer("target_finder.rows", tf["rows"], lo=2),
            ],
            "square_m": square,
            "marker_m": marker,
        },
        "samples": samples,
    }
    return parse(manifest, base_dir=folder, where=where)


def _ic_dictionary(F: Fields, v) -> str:
    """industrial_calibration stores the dictionary as OpenCV's enum value."""
    import cv2

    if isinstance(v, str):
        return aruco_dictionary(F, "target_finder.dictionary", v)[0]
    if not (isinstance(v, int) and not isinstance(v, bool)):
        raise F.fail("target_finder.dictionary", f"OpenCV's dictionary enum or name, got {v!r}")
    for name in sorted(dir(cv2.aruco)):
        if name.startswith("DICT_") and getattr(cv2.aruco, name) == v:
            return name
    raise F.fail("target_finder.dictionary", f"unknown OpenCV dictionary {v!r}")


# --------------------------------------------------------------------------- easy_handeye

# easy_handeye's calibration types, as its parameters name them
_EASY_HANDEYE_SETUPS = {"eye_on_base": "eye_to_hand", "eye_in_hand": "eye_in_hand"}


def _tf(F: Fields, field, v) -> dict:
    """``{translation: {x, y, z}, rotation: {x, y, z, w}}`` as our ``{t, q}``."""
    F.mapping(field, v, required=("translation", "rotation"))
    tr = F.mapping(f"{field}.translation", v["translation"], required=("x", "y", "z"))
    rot = F.mapping(f"{field}.rotation", v["rotation"], required=("x", "y", "z", "w"))
    return {
        "t": [F.number(f"{field}.translation.{k}", tr[k], unit="metres") for k in "xyz"],
        "q": [F.number(f"{field}.rotation.{k}", rot[k]) for k in "xyzw"],
    }


def from_easy_handeye(path, *, setup: str | None = None) -> Manifest:
    """Import easy_handeye2's saved samples (``~/.ros2/easy_handeye2/calibrations/NAME.samples``).

    Each sample holds ``robot`` and ``tracking`` transforms as tf looked them up:
    ``tracking`` is the marker in the tracking (camera) frame, T_C_M; ``robot`` is the tool
    in the base, T_R_E, for ``eye_in_hand`` but the base in the tool, T_E_R, for
    ``eye_on_base`` (easy_handeye inverts it there to reuse an eye-in-hand solver), so it is
    inverted back. ``setup`` ("eye_to_hand" / "eye_in_hand") is read from
    ``parameters.calibration_type`` when the file names it; otherwise it must be given.
    """
    p = Path(path)
    if not p.exists():
        raise ManifestError(f"{p}: no such samples file")
    data = load_yaml(p, error=ManifestError)
    where = str(p)
    F = Fields(where, ManifestError)
    if not isinstance(data, dict) or not isinstance(data.get("samples"), list):
        raise _err(where, "samples", "missing (not an easy_handeye2 samples file)")
    params = data.get("parameters") or {}
    if not isinstance(params, dict):
        raise _err(where, "parameters", f"a mapping, got {params!r}")
    kind = params.get("calibration_type") or ""
    if kind:
        if kind not in _EASY_HANDEYE_SETUPS:
            raise _err(
                where,
                "parameters.calibration_type",
                f"eye_on_base or eye_in_hand, got {kind!r}",
            )
        from_file = _EASY_HANDEYE_SETUPS[kind]
        if setup is not None and setup != from_file:
            raise ManifestError(
                f"{where}: setup={setup!r} contradicts calibration_type {kind!r} in the file"
            )
        setup = from_file
    if setup is None:
        raise _err(
            where,
            "parameters.calibration_type",
            "empty; pass setup='eye_to_hand' (eye_on_base) or 'eye_in_hand'",
        )
    if setup not in SETUPS:
        raise ManifestError(f"setup: one of {SETUPS}, got {setup!r}")
    samples = []
    for i, s in enumerate(data["samples"]):
        f = f"samples[{i}]"
        if not isinstance(s, dict) or "robot" not in s or "tracking" not in s:
            raise _err(where, f, "needs robot and tracking")
        T_robot = pose(where, f"{f}.robot", _tf(F, f"{f}.robot", s["robot"]))
        T_R_E = T_robot if setup == "eye_in_hand" else np.linalg.inv(T_robot)
        samples.append(
            {
                "robot": {"matrix": T_R_E.tolist()},
                "camera_target": _tf(F, f"{f}.tracking", s["tracking"]),
                "name": str(i),
            }
        )
    m = parse({"setup": setup, "samples": samples}, base_dir=p.parent, where=where)
    # easy_handeye writes quaternions (scalar last): its robot poses were {t, q} too.
    return dataclasses.replace(m, robot_form="q", target_form="q")
