"""Recordings for the tests, benchmarks and examples: the real ChArUco recording in
``tests/data`` rebuilt as full images, simulated eye-to-hand recordings with noise, and the
forms a user's files write poses in (ROS tf dicts, quaternions written scalar-first).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from squeeze_jax.core import se3

# ros-industrial's eye-to-hand ChArUco test set, stored as crops that detect exactly as the
# original images (tests/data/charuco_eye_to_hand/README.md); in a source checkout only.
CHARUCO_RECORDING = Path(__file__).resolve().parents[2] / "tests" / "data" / "charuco_eye_to_hand"
# its board (cal_data.yaml), as a manifest's ``target``
CHARUCO_TARGET = {
    "type": "charuco",
    "dictionary": "DICT_6X6_250",
    "squares": [5, 7],
    "square_m": 0.036195,
    "marker_m": 0.018256,
}


def rebuild_recording(out: Path) -> Path:
    """The recording rebuilt in ``out`` as full 1600x1200 images in the
    industrial_calibration layout."""
    DATA = CHARUCO_RECORDING
    crops = yaml.safe_load((DATA / "crops.yaml").read_text())
    W, H = crops["image_size"]
    (out / "images").mkdir()
    for i, c in crops["crops"].items():
        crop = cv2.imread(str(DATA / "crops" / f"{i}.png"), cv2.IMREAD_GRAYSCALE)
        img = np.full((H, W), c["fill"], np.uint8)
        img[c["y"] : c["y"] + crop.shape[0], c["x"] : c["x"] + crop.shape[1]] = crop
        cv2.imwrite(str(out / "images" / f"{i}.png"), img)
    shutil.copytree(DATA / "poses", out / "poses")
    shutil.copy(DATA / "cal_data.yaml", out / "cal_data.yaml")
    return out


def recording_truth():
    """The simulated recordings' truth: (T_C_R, T_E_M), float64 (computed in the caller's
    precision: float32 values unless JAX's x64 mode is on)."""
    T_C_R = np.asarray(se3.from_pose6(np.array([0.3, -0.2, 1.2, 2.0, 0.3, -0.4])), np.float64)
    T_E_M = np.asarray(se3.from_pose6(np.array([0.02, -0.05, 0.1, 0.3, -0.2, 1.0])), np.float64)
    return T_C_R, T_E_M


def simulated_recording(rng, k=20):
    """A recording: T_C_M = T_C_R T_R_E T_E_M with 0.5 mm / 0.05 deg noise.

    ``k`` poses in a 0.3 x 0.6 x 0.3 m box, rx, ry within 0.5 rad and rz within 1 rad (the
    motions a robot cell records). Returns (T_R_E, T_C_M, T_R_C, T_E_M).
    """
    T_C_R, T_E_M = recording_truth()
    p = np.column_stack(
        [
            rng.uniform(0.2, 0.5, k),
            rng.uniform(-0.3, 0.3, k),
            rng.uniform(0.2, 0.5, k),
            rng.uniform(-0.5, 0.5, (k, 2)),
            rng.uniform(-1, 1, k),
        ]
    )
    T_R_E = np.asarray(se3.from_pose6(p), np.float64)
    T_C_M = T_C_R @ T_R_E @ T_E_M
    noise = np.asarray(
        se3.from_pose6(
            np.column_stack([rng.normal(0, 5e-4, (k, 3)), rng.normal(0, np.deg2rad(0.05), (k, 3))])
        )
    )
    return T_R_E, T_C_M @ noise, np.linalg.inv(T_C_R), T_E_M


def wide_recordings(n: int = 100, k: int = 12, seed: int = 0):
    """(T_R_E, T_C_M, T_C_R) of ``n`` recordings of ``k`` random orientations each
    (translations in [-0.3, 0.5] m, 0.5 mm / 0.05 deg noise on the marker poses): many
    pose pairs turn by more than 120 degrees, a few by nearly 180."""
    rng = np.random.default_rng(seed)
    T_C_R, T_E_M = recording_truth()
    T_R_E = np.tile(np.eye(4), (n, k, 1, 1))
    for i in range(n):
        T_R_E[i, :, :3, :3] = Rotation.random(k, random_state=rng.integers(1e9)).as_matrix()
        T_R_E[i, :, :3, 3] = rng.uniform(-0.3, 0.5, (k, 3))
    noise = np.tile(np.eye(4), (n, k, 1, 1))
    rv = rng.normal(0, np.deg2rad(0.05), (n * k, 3))
    noise[..., :3, :3] = Rotation.from_rotvec(rv).as_matrix().reshape(n, k, 3, 3)
    noise[..., :3, 3] = rng.normal(0, 5e-4, (n, k, 3))
    return T_R_E, T_C_R @ T_R_E @ T_E_M @ noise, T_C_R


def tf_dict(T):
    """A transform (4, 4) as a ROS tf dict (``translation`` x y z, ``rotation`` x y z w),
    as easy_handeye2's ``.samples`` files hold them."""
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    t = T[:3, 3]
    return {
        "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
        "rotation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
    }


def written_scalar_first(T):
    """What a reader of [qx, qy, qz, qw] makes of quaternions written [qw, qx, qy, qz]."""
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # x y z w
    out = T.copy()
    out[:, :3, :3] = Rotation.from_quat(np.roll(q, 1, axis=1)).as_matrix()
    return out
