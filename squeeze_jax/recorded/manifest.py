"""Dataset manifests: what a recording holds, read and checked at the boundary.

A manifest (YAML or JSON) lists the samples of a hand-eye recording::

    setup: eye_to_hand                # or eye_in_hand
    camera: {fx: ..., fy: ..., cx: ..., cy: ..., dist: [k1, k2, p1, p2, k3]}   # dist optional
    target: {type: aruco, dictionary: DICT_APRILTAG_36h11, id: 10, size_m: 0.048}
    #   {type: charuco, dictionary: ..., squares: [cols, rows], square_m: ..., marker_m: ...}
    #   {type: chessboard, inner_corners: [cols, rows], square_m: ...}
    samples:
      - robot: {t: [x, y, z], q: [qx, qy, qz, qw]}     # base -> tool; or matrix: 4x4 rows
        image: images/0.png                           # or camera_target: {t:, q:} / matrix

Quaternions are ``[qx, qy, qz, qw]`` (scalar last, Hamilton), translations in metres,
paths relative to the manifest. ``load_manifest`` raises a ``ManifestError`` naming the
field for a missing key, a quaternion that is not unit, a matrix that is not a rotation,
or translations that look like millimetres. ``from_folder`` reads the layout of
ros-industrial's ``industrial_calibration`` test sets (``cal_data.yaml``, ``poses/i.yaml``
as ``x y z qx qy qz qw``, ``images/i.png``), as in ``tests/data/charuco_eye_to_hand``.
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

__all__ = [
    "Manifest",
    "Sample",
    "ManifestError",
    "load_manifest",
    "from_folder",
    "from_easy_handeye",
    "parse",
]

SETUPS = ("eye_to_hand", "eye_in_hand")
TARGET_TYPES = ("aruco", "charuco", "chessboard")
_MAX_T_M = 5.0  # a robot pose further than this from the base is taken for millimetres


class ManifestError(ValueError):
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
    dist: np.ndarray  # (5,) OpenCV k1 k2 p1 p2 k3 (zeros if none)
    target: dict
    samples: tuple[Sample, ...]
    source: str = ""


def _err(where, field, msg) -> ManifestError:
    return ManifestError(f"{where}: {field}: {msg}")


def _vec(where, field, v, n):
    try:
        a = np.asarray(v, np.float64)
    except (TypeError, ValueError):
        raise _err(where, field, f"need {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise _err(where, field, f"need {n} finite numbers, got {v!r}")
    return a


def pose(where: str, field: str, v) -> np.ndarray:
    """A 4x4 float64 transform from ``{t, q}`` (q = [qx, qy, qz, qw]) or ``{matrix}``."""
    if not isinstance(v, dict):
        raise _err(
            where, field, f"need {{t: [x, y, z], q: [qx, qy, qz, qw]}} or {{matrix}}, got {v!r}"
        )
    T = np.eye(4)
    if "matrix" in v:
        try:
            M = np.asarray(v["matrix"], np.float64)
        except (TypeError, ValueError):
            raise _err(where, f"{field}.matrix", "need 4x4 numbers") from None
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise _err(where, f"{field}.matrix", f"need a finite 4x4 matrix, got shape {M.shape}")
        R = M[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0:
            raise _err(
                where,
                f"{field}.matrix",
                "the 3x3 block is not a rotation "
                f"(|R^T R - I| = {np.abs(R.T @ R - np.eye(3)).max():.2g}, "
                f"det {np.linalg.det(R):.3f})",
            )
        if np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise _err(where, f"{field}.matrix", "the last row must be [0, 0, 0, 1]")
        T[:3, :3], T[:3, 3] = R, M[:3, 3]
    else:
        for k in ("t", "q"):
            if k not in v:
                raise _err(where, f"{field}.{k}", "missing")
        t = _vec(where, f"{field}.t", v["t"], 3)
        q = _vec(where, f"{field}.q", v["q"], 4)
        if abs(np.linalg.norm(q) - 1) > 1e-3:
            raise _err(
                where,
                f"{field}.q",
                f"not a unit quaternion (norm {np.linalg.norm(q):.4f}); order is [qx, qy, qz, qw]",
            )
        T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
        T[:3, 3] = t
    return T


def _camera(where, c) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(c, dict):
        raise _err(where, "camera", "need {fx, fy, cx, cy[, dist]}")
    for k in ("fx", "fy", "cx", "cy"):
        if k not in c:
            raise _err(where, f"camera.{k}", "missing")
        if not (isinstance(c[k], int | float) and np.isfinite(c[k]) and c[k] > 0):
            raise _err(where, f"camera.{k}", f"a positive number of pixels, got {c[k]!r}")
    K = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
    dist = np.zeros(5)
    if c.get("dist") is not None:
        d = np.asarray(c["dist"], np.float64)
        if d.ndim != 1 or len(d) not in (4, 5, 8) or not np.all(np.isfinite(d)):
            raise _err(where, "camera.dist", f"[k1, k2, p1, p2(, k3)], got {c['dist']!r}")
        dist = d
    return K, dist


def _target(where, t) -> dict:
    if not isinstance(t, dict) or t.get("type") not in TARGET_TYPES:
        raise _err(where, "target.type", f"one of {TARGET_TYPES}, got {t!r}")
    need = {
        "aruco": ("dictionary", "id", "size_m"),
        "charuco": ("dictionary", "squares", "square_m", "marker_m"),
        "chessboard": ("inner_corners", "square_m"),
    }[t["type"]]
    for k in need:
        if k not in t:
            raise _err(where, f"target.{k}", f"missing (a {t['type']} target needs {need})")
    for k in ("size_m", "square_m", "marker_m"):
        if k in t:
            v = t[k]
            if not (isinstance(v, int | float) and 0 < v < 2):
                raise _err(where, f"target.{k}", f"a length in metres in (0, 2), got {v!r} (mm?)")
    if "dictionary" in t:
        import cv2

        if not hasattr(cv2.aruco, str(t["dictionary"])):
            raise _err(
                where, "target.dictionary", f"not a cv2.aruco dictionary: {t['dictionary']!r}"
            )
    return dict(t)


def parse(data: dict, *, base_dir: str | Path = ".", where: str = "manifest") -> Manifest:
    """A ``Manifest`` from parsed YAML/JSON (``base_dir`` for relative image paths)."""
    if not isinstance(data, dict):
        raise ManifestError(f"{where}: a mapping with setup, camera, target and samples")
    for k in ("setup", "samples"):
        if k not in data:
            raise _err(where, k, "missing (required: setup, camera, target, samples)")
    if data["setup"] not in SETUPS:
        raise _err(where, "setup", f"one of {SETUPS}, got {data['setup']!r}")
    raw = data["samples"]
    if not isinstance(raw, list) or not raw:
        raise _err(where, "samples", "a non-empty list")
    measured = all(isinstance(s, dict) and "camera_target" in s for s in raw)
    for k in ("camera", "target"):
        if k not in data and not measured:
            raise _err(where, k, "missing (required unless every sample gives camera_target)")
    K, dist = _camera(where, data["camera"]) if "camera" in data else (None, np.zeros(5))
    target = _target(where, data["target"]) if "target" in data else {}
    samples = []
    for i, s in enumerate(raw):
        f = f"samples[{i}]"
        if not isinstance(s, dict) or "robot" not in s:
            raise _err(where, f"{f}.robot", "missing")
        T_R_E = pose(where, f"{f}.robot", s["robot"])
        image = T_C_M = None
        if "image" in s:
            image = Path(base_dir) / str(s["image"])
            if not image.exists():
                raise _err(where, f"{f}.image", f"no such file {image}")
        elif "camera_target" in s:
            T_C_M = pose(where, f"{f}.camera_target", s["camera_target"])
        else:
            raise _err(where, f"{f}", "needs image or camera_target")
        samples.append(Sample(T_R_E, image, T_C_M, str(s.get("name", i))))
    t = np.array([s.T_R_E[:3, 3] for s in samples])
    if np.median(np.linalg.norm(t, axis=1)) > _MAX_T_M:
        raise _err(
            where,
            "samples[*].robot.t",
            f"median distance from the base "
            f"{np.median(np.linalg.norm(t, axis=1)):.1f}: give metres, not millimetres",
        )
    return Manifest(data["setup"], K, dist, target, tuple(samples), where)


def load_manifest(path) -> Manifest:
    """Read a YAML or JSON manifest file (see the module docstring)."""
    import yaml

    p = Path(path)
    if p.is_dir():
        return from_folder(p)
    if p.suffix == ".samples":
        return from_easy_handeye(p)
    if not p.exists():
        raise ManifestError(f"{p}: no such manifest")
    try:
        data = json.loads(p.read_text()) if p.suffix == ".json" else yaml.safe_load(p.read_text())
    except (json.JSONDecodeError, yaml.YAMLError) as e:
        kind = "JSON" if p.suffix == ".json" else "YAML"
        raise ManifestError(f"{p}: not valid {kind} ({e})") from e
    return parse(data, base_dir=p.parent, where=str(p))


def from_folder(folder, *, setup: str = "eye_to_hand") -> Manifest:
    """Import an ``industrial_calibration`` folder: ``cal_data.yaml`` with ``data: [{image,
    pose}]``, the board in ``target_finder`` and the intrinsics in ``intrinsics``; each pose
    file ``x, y, z, qx, qy, qz, qw`` (base -> tool)."""
    import yaml

    folder = Path(folder)
    cal = folder / "cal_data.yaml"
    if not cal.exists():
        raise ManifestError(f"{folder}: no cal_data.yaml (not an industrial_calibration folder)")
    data = yaml.safe_load(cal.read_text())
    where = str(cal)
    samples = []
    for i, item in enumerate(data.get("data") or []):
        pp = yaml.safe_load((folder / item["pose"]).read_text())
        try:
            robot = {
                "t": [pp["x"], pp["y"], pp["z"]],
                "q": [pp["qx"], pp["qy"], pp["qz"], pp["qw"]],
            }
        except KeyError as e:
            raise _err(where, f"data[{i}].pose", f"{item['pose']} lacks {e}") from None
        samples.append({"robot": robot, "image": item["image"], "name": Path(item["image"]).stem})
    tf = data.get("target_finder") or {}
    intr = data.get("intrinsics") or {}
    if tf.get("type") != "CharucoGridTargetFinder":
        raise _err(
            where, "target_finder.type", f"CharucoGridTargetFinder expected, got {tf.get('type')!r}"
        )
    dict_name = _ic_dictionary(tf.get("dictionary"))
    manifest = {
        "setup": setup,
        "camera": {k: float(intr[k]) for k in ("fx", "fy", "cx", "cy")},
        "target": {
            "type": "charuco",
            "dictionary": dict_name,
            "squares": [int(tf["cols"]), int(tf["rows"])],
            "square_m": float(tf["chessboard_dim"]),
            "marker_m": float(tf["aruco_marker_dim"]),
        },
        "samples": samples,
    }
    return parse(manifest, base_dir=folder, where=where)


def _ic_dictionary(v) -> str:
    """industrial_calibration stores the dictionary as OpenCV's enum value."""
    import cv2

    if isinstance(v, str):
        return v
    for name in dir(cv2.aruco):
        if name.startswith("DICT_") and getattr(cv2.aruco, name) == v:
            return name
    raise ManifestError(f"target_finder.dictionary: unknown OpenCV dictionary {v!r}")


# easy_handeye's calibration types, as its parameters name them
_EASY_HANDEYE_SETUPS = {"eye_on_base": "eye_to_hand", "eye_in_hand": "eye_in_hand"}


def _tf(where, field, v) -> dict:
    """``{translation: {x, y, z}, rotation: {x, y, z, w}}`` as our ``{t, q}``."""
    try:
        tr, rot = v["translation"], v["rotation"]
        return {
            "t": [tr["x"], tr["y"], tr["z"]],
            "q": [rot["x"], rot["y"], rot["z"], rot["w"]],
        }
    except (KeyError, TypeError) as e:
        raise _err(
            where, field, f"need translation {{x, y, z}} and rotation {{x, y, z, w}} ({e})"
        ) from None


def from_easy_handeye(path, *, setup: str | None = None) -> Manifest:
    """Import easy_handeye2's saved samples (``~/.ros2/easy_handeye2/calibrations/NAME.samples``).

    Each sample holds ``robot`` and ``tracking`` transforms as tf looked them up:
    ``tracking`` is the marker in the tracking (camera) frame, T_C_M; ``robot`` is the tool
    in the base, T_R_E, for ``eye_in_hand`` but the base in the tool, T_E_R, for
    ``eye_on_base`` (easy_handeye inverts it there to reuse an eye-in-hand solver), so it is
    inverted back. ``setup`` ("eye_to_hand" / "eye_in_hand") is read from
    ``parameters.calibration_type`` when the file names it; otherwise it must be given.
    """
    import yaml

    p = Path(path)
    if not p.exists():
        raise ManifestError(f"{p}: no such samples file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ManifestError(f"{p}: not valid YAML ({e})") from e
    where = str(p)
    if not isinstance(data, dict) or not isinstance(data.get("samples"), list):
        raise _err(where, "samples", "missing (not an easy_handeye2 samples file)")
    kind = (data.get("parameters") or {}).get("calibration_type") or ""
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
        T_robot = pose(where, f"{f}.robot", _tf(where, f"{f}.robot", s["robot"]))
        T_R_E = T_robot if setup == "eye_in_hand" else np.linalg.inv(T_robot)
        samples.append(
            {
                "robot": {"matrix": T_R_E.tolist()},
                "camera_target": _tf(where, f"{f}.tracking", s["tracking"]),
                "name": str(i),
            }
        )
    return parse({"setup": setup, "samples": samples}, base_dir=p.parent, where=where)
