"""Reading a recording from disk: a manifest file (YAML or JSON, ``recorded.manifest``), or
another tool's layout read as a manifest.

``from_folder`` reads the layout of ros-industrial's ``industrial_calibration`` test sets
(``cal_data.yaml``, ``poses/i.yaml`` as ``x y z qx qy qz qw``, ``images/i.png``), as in
``tests/data/charuco_eye_to_hand``; its paths must stay inside the folder.
``from_easy_handeye`` reads easy_handeye2's saved samples (``NAME.samples``: the robot and
tracking transforms of each sample, as tf looked them up).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from squeeze_jax.core.schema import Fields, inside, load_yaml, read_text
from squeeze_jax.recorded.manifest import (
    SETUPS,
    Manifest,
    ManifestError,
    aruco_dictionary,
    check_distances,
    field_error,
    length,
    parse,
    pose,
)

__all__ = ["from_easy_handeye", "from_folder", "load_manifest"]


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
            raise field_error(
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
    check_distances(F, "data[*].pose", T4, "the base", range(len(T)))
    tf = F.mapping(
        "target_finder",
        data["target_finder"],
        required=("type", "rows", "cols", "chessboard_dim", "aruco_marker_dim", "dictionary"),
    )
    if tf["type"] != "CharucoGridTargetFinder":
        raise field_error(
            where, "target_finder.type", f"CharucoGridTargetFinder expected, got {tf['type']!r}"
        )
    square = length(F, "target_finder.chessboard_dim", tf["chessboard_dim"])
    marker = length(F, "target_finder.aruco_marker_dim", tf["aruco_marker_dim"])
    if marker >= square:
        raise field_error(where, "target_finder.aruco_marker_dim", "must be < chessboard_dim")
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
        raise field_error(where, "samples", "missing (not an easy_handeye2 samples file)")
    params = data.get("parameters") or {}
    if not isinstance(params, dict):
        raise field_error(where, "parameters", f"a mapping, got {params!r}")
    kind = params.get("calibration_type") or ""
    if kind:
        if kind not in _EASY_HANDEYE_SETUPS:
            raise field_error(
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
        raise field_error(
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
            raise field_error(where, f, "needs robot and tracking")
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
