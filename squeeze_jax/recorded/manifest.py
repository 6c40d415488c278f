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

``load_manifest`` and the readers of other tools' layouts (``from_folder``,
``from_easy_handeye``) are in ``recorded.readers``. A manifest whose samples all give
``camera_target`` needs no ``camera`` or ``target``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.core.schema import Fields, SchemaError, intrinsics_problem

__all__ = [
    "Manifest",
    "Sample",
    "ManifestError",
    "SETUPS",
    "TARGET_TYPES",
    "parse",
    "parse_camera",
    "parse_target",
    "aruco_dictionary",
    "check_distances",
    "field_error",
    "length",
    "pose",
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
    # or the grey uint8 image itself (a frame read from a bag: recorded.bag.from_bag)
    pixels: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)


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


def field_error(where, field, msg) -> ManifestError:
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


def length(F: Fields, field: str, v) -> float:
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
        out["size_m"] = length(F, "target.size_m", t["size_m"])
    elif kind == "charuco":
        cols, rows = F.numbers("target.squares", t["squares"], 2, lo=2, hi=1000, integers=True)
        out["squares"] = [int(cols), int(rows)]
        out["square_m"] = length(F, "target.square_m", t["square_m"])
        out["marker_m"] = length(F, "target.marker_m", t["marker_m"])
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
        out["square_m"] = length(F, "target.square_m", t["square_m"])
    return out


def parse_camera(data, where: str = "camera"):
    """``(K, dist, resolution)`` from a manifest's ``camera`` mapping (``{fx, fy, cx, cy,
    dist?, resolution?}``), checked as ``parse`` checks it."""
    return _camera(Fields(where, ManifestError), data)


def parse_target(data, where: str = "target") -> dict:
    """A manifest's ``target`` mapping, checked as ``parse`` checks it."""
    return _target(Fields(where, ManifestError), data)


def check_distances(F: Fields, field: str, T: np.ndarray, what: str, index) -> None:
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
            raise field_error(
                where, k, "missing (required unless every sample gives camera_target)"
            )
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
            raise field_error(where, f, "gives both image and camera_target: keep one")
        if "image" in s:
            if not isinstance(s["image"], str) or not s["image"]:
                raise field_error(where, f"{f}.image", f"a file path, got {s['image']!r}")
            image = Path(base_dir) / s["image"]
            if not image.exists():
                raise field_error(where, f"{f}.image", f"no such file {image}")
        elif "camera_target" in s:
            T_C_M, form = _pose(F, f"{f}.camera_target", s["camera_target"])
            forms["target"].add(form)
        else:
            raise field_error(where, f, "needs image or camera_target")
        name = s.get("name", i)
        if isinstance(name, bool) or not isinstance(name, str | int):
            raise field_error(where, f"{f}.name", f"a name (text or integer), got {name!r}")
        name = str(name)
        if name in seen:
            raise field_error(where, f"{f}.name", f"{name!r} is also {seen[name]}'s name")
        seen[name] = f
        samples.append(Sample(T_R_E, image, T_C_M, name))
    T_R_E = np.array([s.T_R_E for s in samples])
    check_distances(F, "samples[*].robot.t", T_R_E, "the base", range(len(samples)))
    given = [i for i, s in enumerate(samples) if s.T_C_M is not None]
    if given:
        T_C_M = np.array([samples[i].T_C_M for i in given])
        check_distances(F, "samples[*].camera_target.t", T_C_M, "the camera", given)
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
