"""Calibration: the camera in the robot base from pose estimates and forward kinematics.

Frames: R robot base, E end-effector, C camera (fixed in the world, eye-to-hand), M a
marker rigidly attached to E. Every function is pure, batched over leading dims and
jittable; inputs are checked at the Python boundary (``ValueError`` naming the argument),
inside ``jit`` bad input gives ``valid = False`` and a finite placeholder, never NaN.

- ``single``: ``calibrate``, one pose (paper Eq. 4).
- ``multi_pose``: ``calibrate_multi``, one ``T_C_R`` from K simultaneous estimates.
- ``methods``: ``hand_eye``, the seven classic hand-eye methods (``HAND_EYE_METHODS``)
  behind one entry point; ``ax_xb`` holds the AX = XB solvers (tsai, park, horaud,
  daniilidis, andreff), ``robot_world`` the AY = ZB ones (shah, li), ``conditioning`` the
  per-method test of the motion set behind ``valid``.
- ``refinement``: ``refine``, Levenberg-Marquardt on both unknowns.
- ``poses``: the pose-set helpers they share.
"""

from squeeze_jax.calibration.conditioning import COND_LIMITS
from squeeze_jax.calibration.methods import HAND_EYE_METHODS, OPENCV_TSAI_PAIR_ANGLES, hand_eye
from squeeze_jax.calibration.multi_pose import calibrate_multi
from squeeze_jax.calibration.pixels import (
    PixelFit,
    pad_observations,
    refine_and_validate,
    refine_pixels,
)
from squeeze_jax.calibration.refinement import refine
from squeeze_jax.calibration.single import calibrate

__all__ = [
    "calibrate",
    "calibrate_multi",
    "hand_eye",
    "refine",
    "refine_pixels",
    "refine_and_validate",
    "pad_observations",
    "PixelFit",
    "HAND_EYE_METHODS",
    "OPENCV_TSAI_PAIR_ANGLES",
    "COND_LIMITS",
]
