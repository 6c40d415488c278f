"""OpenCV's hand-eye solvers as the references of the tests, benchmarks and examples: the
method tables and the eye-to-hand call.

OpenCV's eye-to-hand call (``squeeze_jax.calibration.ax_xb``'s module docstring):
``cv2.calibrateHandEye(R/t of inv(T_R_E), R/t of T_C_M)`` -> ``T_R_C``;
``cv2.calibrateRobotWorldHandEye(R/t of T_C_M, R/t of T_R_E)`` -> ``(T_M_E, T_C_R)``.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.calibration import hand_eye

# ``hand_eye``'s AX=XB methods -> cv2.calibrateHandEye's flag.
OPENCV_HAND_EYE = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
# ``hand_eye``'s robot-world methods (A_k Y = Z B_k) -> cv2.calibrateRobotWorldHandEye's flag.
OPENCV_ROBOT_WORLD = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}


def opencv_hand_eye(T_R_E, T_C_M, method="tsai"):
    """cv2.calibrateHandEye's T_R_C (4, 4) for one recording (the eye-to-hand call)."""
    G = np.linalg.inv(T_R_E)  # eye-to-hand: OpenCV takes base -> gripper, gives cam -> base
    R, t = cv2.calibrateHandEye(
        G[:, :3, :3], G[:, :3, 3], T_C_M[:, :3, :3], T_C_M[:, :3, 3], method=OPENCV_HAND_EYE[method]
    )
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t.ravel()
    return T


def distance_to_opencv(T_R_E, T_C_M, method, pair_angles=None):
    """How far ``hand_eye``'s camera is from cv2.calibrateHandEye's with the same method on
    one eye-to-hand recording: (translation m, rotation deg) of T_R_C."""
    T_R_C_cv = opencv_hand_eye(T_R_E, T_C_M, method)
    T_C_R, _, ok = hand_eye(T_R_E, T_C_M, method=method, pair_angles=pair_angles)
    assert bool(ok)
    T_R_C = np.linalg.inv(np.asarray(T_C_R, np.float64))
    dr = np.degrees(Rotation.from_matrix(T_R_C_cv[:3, :3].T @ T_R_C[:3, :3]).magnitude())
    return np.linalg.norm(T_R_C[:3, 3] - T_R_C_cv[:3, 3]), dr
