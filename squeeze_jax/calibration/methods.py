"""``hand_eye``: the seven hand-eye methods behind one checked, batched entry point.

Frames: R robot base, E end-effector, C camera (fixed in the world, eye-to-hand), M a
marker rigidly attached to E. ``T_a_b`` is the pose of frame b in a. Every function is
pure, batched over leading dims (independent problems) and jittable. Inputs are checked at
the Python boundary (``ValueError`` naming the argument); inside ``jit`` bad input gives
``valid = False`` and a finite placeholder (identity), never NaN.

Model (K poses k)::

    T_C_M_k = T_C_R @ T_R_E_k @ T_E_M          (unknowns T_C_R and T_E_M)

The AX = XB methods are in ``calibration.ax_xb``, the robot-world AY = ZB ones in
``calibration.robot_world``; ``calibration.conditioning`` decides, from the data, whether
a method's answer is ``valid``.

``pair_angles`` selects the pairs the AX = XB methods solve on (rotation and translation)
by the angle both motions turn; the conditioning runs on the selected pairs.
``OPENCV_TSAI_PAIR_ANGLES`` is OpenCV's selection for Tsai (since 4.10); the default reads
every pair (docs/handeye.md measures both).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.ax_xb import AXXB_SOLVERS, QUAT_SIGN_METHODS, pair_signs
from squeeze_jax.calibration.conditioning import motion_conditioning
from squeeze_jax.calibration.poses import (
    all_rigid,
    check_poses,
    chordal_mean,
    pair_motions,
    rigid_mm,
    sanitize_poses,
)
from squeeze_jax.calibration.robot_world import li, shah
from squeeze_jax.core import se3
from squeeze_jax.core.checks import finite_p
from squeeze_jax.core.linalg import after, as_common_dtype

__all__ = [
    "HAND_EYE_METHODS",
    "OPENCV_TSAI_PAIR_ANGLES",
    "hand_eye",
    "hand_eye_raw",
    "hand_eye_unchecked",
]

HAND_EYE_METHODS = ("tsai", "park", "horaud", "daniilidis", "andreff", "shah", "li")
# The pairs OpenCV's Tsai keeps (calibrateHandEye since 4.10): both motions' Tsai vectors
# |P| = 2 sin(angle / 2) within [0.3, 1.7], i.e. angles within [17.25, 116.42] deg. Passed
# as ``hand_eye(..., pair_angles=OPENCV_TSAI_PAIR_ANGLES)`` ours gives OpenCV's answer.
OPENCV_TSAI_PAIR_ANGLES = (2.0 * float(np.arcsin(0.15)), 2.0 * float(np.arcsin(0.85)))


def _hand_eye_single(T_R_E, T_C_M, method, raw=False, pair_angles=None):
    """One problem: (T_C_R, T_E_M, valid), or with ``raw`` the unmasked answer, the flag
    and the predicted error (for benchmarks/hand_eye_conditioning.py). ``pair_angles``
    (lo, hi) rad: only the pairs within it enter the solve (rotation and translation)."""
    dt = T_R_E.dtype
    K = T_R_E.shape[0]
    eye = jnp.eye(4, dtype=dt)
    if K < 3:
        return eye, eye, jnp.array(False)
    ok_in = all_rigid(T_R_E) & all_rigid(T_C_M)
    T_R_E, T_C_M = sanitize_poses(T_R_E), sanitize_poses(T_C_M)
    w, ok, err = motion_conditioning(T_R_E, T_C_M, method, pair_angles)
    ok = ok & ok_in
    T_R_E, T_C_M = after((T_R_E, T_C_M), ok)
    if method in AXXB_SOLVERS:
        RA, tA = pair_motions(T_R_E)
        RB, tB = pair_motions(T_C_M)
        # The selected pairs also weigh the translation; without a selection it reads
        # every pair, as before (bit for bit).
        wt = None if pair_angles is None else w
        if method in QUAT_SIGN_METHODS:
            sb = pair_signs(RA, tA, RB, tB)
            RX, tX, ok_m = AXXB_SOLVERS[method](RA, tA, RB, tB, w, sb, wt=wt)
        else:
            RX, tX, ok_m = AXXB_SOLVERS[method](RA, tA, RB, tB, w, wt=wt)
        T_R_C = se3.make_unchecked(RX, tX)
        T_C_R = se3.inverse_unchecked(T_R_C)
        T_E_M = chordal_mean(rigid_mm(rigid_mm(se3.inverse_unchecked(T_R_E), T_R_C), T_C_M))
    else:
        args = (T_C_M[:, :3, :3], T_C_M[:, :3, 3], T_R_E[:, :3, :3], T_R_E[:, :3, 3])
        if method == "shah":
            RY, tY, RZ, tZ, ok_m = shah(*args)
        else:
            RY, tY, RZ, tZ = li(*args)
            ok_m = jnp.array(True)
        T_C_R = se3.make_unchecked(RZ, tZ)
        T_E_M = se3.inverse_unchecked(se3.make_unchecked(RY, tY))
    ok = ok & ok_m & jnp.all(finite_p(T_C_R)) & jnp.all(finite_p(T_E_M))
    if raw:
        return T_C_R, T_E_M, ok, err
    return jnp.where(ok, T_C_R, eye), jnp.where(ok, T_E_M, eye), ok


@functools.partial(jax.jit, static_argnames=("method", "pair_angles"))
def hand_eye_unchecked(T_R_E, T_C_M, method="tsai", pair_angles=None):
    """Batched hand-eye without input checks: (T_C_R, T_E_M, valid)."""
    f = functools.partial(_hand_eye_single, method=method, pair_angles=pair_angles)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4)->(4,4),(4,4),()")(T_R_E, T_C_M)


@functools.partial(jax.jit, static_argnames=("method", "pair_angles"))
def hand_eye_raw(T_R_E, T_C_M, method="tsai", pair_angles=None):
    """``hand_eye_unchecked`` without the placeholders: (T_C_R, T_E_M, valid, predicted error)."""
    f = functools.partial(_hand_eye_single, method=method, raw=True, pair_angles=pair_angles)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4)->(4,4),(4,4),(),()")(T_R_E, T_C_M)


def _check_pair_angles(pair_angles, method):
    """``pair_angles`` as a static (lo, hi) tuple of floats, or ``ValueError``."""
    if pair_angles is None:
        return None
    if method not in AXXB_SOLVERS:
        raise ValueError(
            f"pair_angles: selects pose pairs of the AX=XB methods {tuple(AXXB_SOLVERS)}; "
            f"{method!r} solves on the poses themselves"
        )
    try:
        lo, hi = (float(a) for a in pair_angles)
    except jax.errors.ConcretizationTypeError:
        raise ValueError(
            "pair_angles: must be concrete numbers (static under jax.jit: pass them from "
            "outside the traced function), got traced values"
        ) from None
    except (TypeError, ValueError):
        raise ValueError(
            f"pair_angles: expected (min, max) angles in radians, got {pair_angles!r}"
        ) from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo < hi <= np.pi):
        raise ValueError(
            f"pair_angles: expected 0 <= min < max <= pi (radians), got ({lo!r}, {hi!r})"
        )
    return lo, hi


def hand_eye(T_R_E, T_C_M, method="tsai", *, pair_angles=None):
    """Eye-to-hand calibration with a marker on the hand: ``(T_C_R, T_E_M, valid)``.

    ``T_R_E`` (..., K, 4, 4) forward kinematics, ``T_C_M`` (..., K, 4, 4) marker poses in
    the camera, K >= 3; batch dims broadcast. ``method`` one of ``HAND_EYE_METHODS``:

    * AX = XB on all K(K-1)/2 pose pairs (see module docstring for A, B, X = T_R_C):
      ``tsai`` (Tsai-Lenz 1989, modified Rodrigues vectors), ``park`` (Park-Martin 1994,
      log map + polar decomposition), ``horaud`` (Horaud-Dornaika 1995, quaternion
      eigenvector), ``daniilidis`` (1999, dual-quaternion null space), ``andreff`` (2001,
      linear Kronecker system, rotation and translation jointly). Rotation-then-
      translation methods solve ``(R_A - I) t_X = R_X t_B - t_A`` by least squares.
    * Robot-world A_k Y = Z B_k on the K poses, both unknowns at once: ``shah`` (2013,
      Kronecker SVD then translation least squares) and ``li`` (2010, one linear system
      in both rotations and translations, rotations re-orthonormalised).

    ``valid`` is False (identity placeholders) where an input pose fails
    ``checks.transform_p`` (non-finite, not rigid within the dtype's tolerance, last row not
    (0, 0, 0, 1)), K < 3, the motion set is too ill-conditioned for ``method`` in the
    input's precision (module docstring: fewer than two rotation axes, motions too small,
    180-degree pairs for the sign-reading methods, R_X near 180 degrees for tsai), or the
    result is not finite. On noise-free data a valid answer is right to ~sqrt(eps) (rad, m).

    ``pair_angles`` (min, max) in radians, for the AX = XB methods: only the pose pairs
    whose hand and marker motions both turn by an angle within it enter the solve, for the
    rotation and the translation alike, and the conditioning test runs on them (a set
    left with too few is not valid). ``None`` (default) uses every pair.
    ``OPENCV_TSAI_PAIR_ANGLES`` (17.25 to 116.42 degrees) is the selection OpenCV's Tsai
    makes (``cv2.calibrateHandEye`` since 4.10); with it ``method="tsai"`` gives OpenCV's
    answer (to 1e-12 m in float64 on ``tests/recorded/test_recorded.py``'s recording). Every pair
    is the default because dropping the wide motions costs accuracy where a recording has
    them: on the wide recordings of ``examples/hand_eye_vs_opencv.py`` the selection puts
    the camera 0.749 mm from the truth on average against 0.542 mm with every pair, and
    on its robot-cell recordings the two are the same, 0.908 mm (docs/handeye.md).

    Example::

        T_C_R, T_E_M, ok = hand_eye(T_R_E, T_C_M, "tsai", pair_angles=OPENCV_TSAI_PAIR_ANGLES)
    """
    if method not in HAND_EYE_METHODS:
        raise ValueError(f"method: expected one of {HAND_EYE_METHODS}, got {method!r}")
    pair_angles = _check_pair_angles(pair_angles, method)
    T_R_E = check_poses("T_R_E", T_R_E, min_k=3)
    T_C_M = check_poses("T_C_M", T_C_M, T_R_E.shape[-3])
    T_R_E, T_C_M = as_common_dtype(T_R_E, T_C_M)
    return hand_eye_unchecked(T_R_E, T_C_M, method=method, pair_angles=pair_angles)
