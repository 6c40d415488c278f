"""Shared helpers of the tests, benchmarks and examples (like ``numpy.testing``).

``from squeeze_jax.testing import simulated_recording, OPENCV_HAND_EYE, ...``: recordings
(the real ChArUco recording rebuilt, simulated eye-to-hand recordings), pose builders,
OpenCV's hand-eye references, MuJoCo C and DH reference kinematics, a fake renderer, the
Hypothesis example counts and a benchmark timer.

This package sits above every layer of the library (it may import any of them) and nothing
in the library imports it. It does not import pytest, so examples and benchmarks run
without the dev dependencies.
"""

from squeeze_jax.testing.fakes import FakeFrame, FakeRenderer
from squeeze_jax.testing.fuzzing import FUZZ_SCALE, fuzz_examples
from squeeze_jax.testing.opencv import (
    OPENCV_HAND_EYE,
    OPENCV_ROBOT_WORLD,
    distance_to_opencv,
    opencv_hand_eye,
)
from squeeze_jax.testing.pixel_recordings import perturbed, simulated_pixel_recording
from squeeze_jax.testing.poses import (
    random_joints,
    rotvec_transform,
    start_poses,
    transform,
    unit_vectors,
)
from squeeze_jax.testing.recordings import (
    CHARUCO_RECORDING,
    CHARUCO_TARGET,
    rebuild_recording,
    recording_truth,
    simulated_recording,
    tf_dict,
    wide_recordings,
    written_scalar_first,
)
from squeeze_jax.testing.reference import (
    IK_ITERS,
    UR5E_A,
    UR5E_ALPHA,
    UR5E_D,
    mujoco_fk,
    mujoco_ik_loop,
    ur5e_dh_flange,
)
from squeeze_jax.testing.timing import median_seconds

__all__ = [
    "CHARUCO_RECORDING",
    "CHARUCO_TARGET",
    "FUZZ_SCALE",
    "IK_ITERS",
    "OPENCV_HAND_EYE",
    "OPENCV_ROBOT_WORLD",
    "UR5E_A",
    "UR5E_ALPHA",
    "UR5E_D",
    "FakeFrame",
    "FakeRenderer",
    "distance_to_opencv",
    "fuzz_examples",
    "median_seconds",
    "mujoco_fk",
    "mujoco_ik_loop",
    "opencv_hand_eye",
    "perturbed",
    "random_joints",
    "rebuild_recording",
    "recording_truth",
    "rotvec_transform",
    "simulated_pixel_recording",
    "simulated_recording",
    "start_poses",
    "tf_dict",
    "transform",
    "unit_vectors",
    "ur5e_dh_flange",
    "wide_recordings",
    "written_scalar_first",
]
