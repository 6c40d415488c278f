"""Simulated recordings in pixels, for the pixel refinement's tests and coverage study.

A chessboard target's inner corners are projected through OpenCV's camera model
(``cv2.projectPoints``, the oracle, not the library's own model) at board poses drawn so
that every corner is in the image, with Gaussian corner noise; the robot poses follow
from the true calibration, optionally with robot-pose noise. Each sample's own target pose
is measured by ``cv2.solvePnP`` on its noisy corners, as ``calibrate.py`` does.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.testing.poses import rotvec_transform, transform

__all__ = [
    "PIXEL_K",
    "PIXEL_DIST",
    "PixelRecording",
    "chessboard_points",
    "perturbed",
    "pixel_truth",
    "simulated_pixel_recording",
]

# The RealSense D435 color camera of the design brief (640 x 480) and a mild distortion.
PIXEL_K = np.array([[614.0474, 0.0, 320.4499], [0.0, 614.0447, 244.8173], [0.0, 0.0, 1.0]])
PIXEL_DIST = np.array([0.05, -0.12, 0.0005, -0.0003, 0.03])


class PixelRecording(NamedTuple):
    """A simulated recording (``simulated_pixel_recording``); k samples, n corners each."""

    T_R_E: np.ndarray  # (k, 4, 4) the robot poses as reported (with robot noise)
    observations: list  # k x (object_points (n, 3) m, image_points (n, 2) px, noisy)
    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (D,) OpenCV's distortion vector
    image_size: tuple  # (width, height) px
    T_fixed: np.ndarray  # (4, 4) the truth: T_R_C (eye-to-hand) or T_E_C (eye-in-hand)
    T_moving: np.ndarray  # (4, 4) the truth: T_E_M or T_R_M
    T_C_M: np.ndarray  # (k, 4, 4) each sample's target pose by cv2.solvePnP
    T_C_M_true: np.ndarray  # (k, 4, 4)
    T_R_E_true: np.ndarray  # (k, 4, 4)
    setup: str


def chessboard_points(board=(7, 5), square: float = 0.03) -> np.ndarray:
    """(nx * ny, 3) inner corners of a chessboard in its frame M, OpenCV's order (x fastest)
    from the origin corner, z = 0, ``square`` m apart."""
    nx, ny = board
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny)), -1).reshape(-1, 2)
    return np.column_stack([g * square, np.zeros(len(g))]).astype(np.float64)


def _look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """T (4, 4) of an optical frame (z forward, y down) at ``eye`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return transform(np.column_stack([x, y, z]), eye)


def pixel_truth(setup: str):
    """The true (T_fixed, T_moving) of the simulated recordings, float64.

    eye_to_hand: the camera 1.1 m from the base looking at the workspace (T_R_C) and the
    board 8 cm off the flange (T_E_M); eye_in_hand: the camera 6 cm off the flange looking
    along the tool (T_E_C) and the board on the table (T_R_M).
    """
    if setup == "eye_to_hand":
        T_fixed = _look_at((1.0, -0.35, 0.75), (0.4, 0.0, 0.3))
        T_moving = rotvec_transform([0.1, -0.2, 0.3], [0.01, 0.02, 0.08])
    elif setup == "eye_in_hand":
        T_fixed = rotvec_transform([0.05, -0.08, 1.6], [0.06, -0.01, 0.04])
        T_moving = rotvec_transform([0.0, 0.0, 0.7], [0.55, 0.1, 0.02])
    else:
        raise ValueError(f"setup: 'eye_to_hand' or 'eye_in_hand', got {setup!r}")
    return T_fixed, T_moving


def perturbed(T, rng, t_m: float = 1e-3, r_rad: float = float(np.deg2rad(1.0))):
    """``T`` (4, 4) moved by exactly ``t_m`` along a random direction and turned by exactly
    ``r_rad`` about a random axis (right increment)."""
    a, b = rng.normal(size=(2, 3))
    dT = rotvec_transform(r_rad * a / np.linalg.norm(a), t_m * b / np.linalg.norm(b))
    out = T @ dT
    out[:3, 3] = T[:3, 3] + dT[:3, 3]
    return out


def _board_pose(rng, points, K, dist, image_size, distance, tilt, spin, margin):
    """A board pose T_C_M with every corner in the image ``margin`` px from its edges."""
    W, H = image_size
    c_M = 0.5 * (points.min(0) + points.max(0))
    for _ in range(1000):
        z = rng.uniform(*distance)
        u, v = rng.uniform(0.3 * W, 0.7 * W), rng.uniform(0.3 * H, 0.7 * H)
        c_C = z * np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        ang = np.array([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), 0.0])
        R = (
            Rotation.from_rotvec([0.0, 0.0, rng.uniform(-spin, spin)])
            * Rotation.from_euler("xy", ang[:2])
        ).as_matrix()
        T = transform(R, c_C - R @ c_M)
        p_C = points @ R.T + T[:3, 3]
        if np.any(p_C[:, 2] < 0.1):
            continue
        uv = cv2.projectPoints(points, cv2.Rodrigues(R)[0], T[:3, 3], K, dist)[0].reshape(-1, 2)
        if np.all((uv >= margin) & (uv <= np.array([W - 1, H - 1]) - margin)):
            return T
    raise RuntimeError("no board pose with every corner in view (distance too small?)")


def simulated_pixel_recording(
    rng,
    k: int,
    *,
    setup: str,
    noise_px: float,
    robot_noise=(0.0, 0.0),
    board=(7, 5),
    square: float = 0.03,
    K=None,
    dist=None,
    image_size=(640, 480),
    distance=(0.45, 0.9),
    tilt_rad: float = float(np.deg2rad(35.0)),
    spin_rad: float = float(np.deg2rad(45.0)),
    margin_px: float = 10.0,
    truth=None,
) -> PixelRecording:
    """A recording of ``k`` samples of a chessboard (``board`` inner corners, ``square``
    m) in the ``setup`` ("eye_to_hand" | "eye_in_hand") of ``pixel_truth`` (or
    ``truth = (T_fixed, T_moving)``).

    Board poses in the camera: the centre 0.45-0.9 m away (``distance``) inside the middle
    of the image, tilted up to ``tilt_rad`` about its x and y axes and spun up to
    ``spin_rad`` about the optical axis, every corner ``margin_px`` inside the image. Pixels
    by ``cv2.projectPoints`` with ``K`` (default ``PIXEL_K``) and ``dist`` (default
    ``PIXEL_DIST``) plus N(0, ``noise_px``^2) per coordinate; the reported robot poses get
    ``robot_noise = (t_sd_m, r_sd_rad)`` per axis (translation in the base, rotation a
    right increment). Returns a ``PixelRecording``.
    """
    K = PIXEL_K if K is None else np.asarray(K, np.float64)
    dist = PIXEL_DIST if dist is None else np.asarray(dist, np.float64)
    T_fixed, T_moving = pixel_truth(setup) if truth is None else truth
    points = chessboard_points(board, square)
    t_sd, r_sd = robot_noise
    T_C_M_true, T_R_E_true, T_R_E, T_C_M, observations = [], [], [], [], []
    for _ in range(k):
        T = _board_pose(rng, points, K, dist, image_size, distance, tilt_rad, spin_rad, margin_px)
        if setup == "eye_to_hand":  # T_C_M = inv(T_R_C) T_R_E T_E_M
            T_re = T_fixed @ T @ np.linalg.inv(T_moving)
        else:  # T_C_M = inv(T_E_C) inv(T_R_E) T_R_M
            T_re = T_moving @ np.linalg.inv(T) @ np.linalg.inv(T_fixed)
        rv = cv2.Rodrigues(T[:3, :3])[0]
        uv = cv2.projectPoints(points, rv, T[:3, 3], K, dist)[0].reshape(-1, 2)
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
        ok, rvec, tvec = cv2.solvePnP(points, uv, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise RuntimeError("cv2.solvePnP failed on a simulated sample")
        noisy = T_re.copy()
        if t_sd > 0 or r_sd > 0:
            noisy = T_re @ rotvec_transform(rng.normal(0.0, r_sd, 3), np.zeros(3))
            noisy[:3, 3] = T_re[:3, 3] + rng.normal(0.0, t_sd, 3)
        T_C_M_true.append(T)
        T_R_E_true.append(T_re)
        T_R_E.append(noisy)
        T_C_M.append(rotvec_transform(rvec.ravel(), tvec.ravel()))
        observations.append((points.copy(), uv))
    return PixelRecording(
        np.array(T_R_E),
        observations,
        K,
        dist,
        tuple(image_size),
        T_fixed,
        T_moving,
        np.array(T_C_M),
        np.array(T_C_M_true),
        np.array(T_R_E_true),
        setup,
    )
