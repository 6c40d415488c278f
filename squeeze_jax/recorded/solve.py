"""The hand-eye solvers on a recording, refined, and the per-sample residuals they leave."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.calibration.methods import (
    HAND_EYE_METHODS,
    OPENCV_TSAI_PAIR_ANGLES,
    hand_eye_unchecked,
)
from squeeze_jax.calibration.refinement import refine_unchecked
from squeeze_jax.core.jit import QUICK_COMPILE, top_level

__all__ = ["ROT_SCALE_M", "TSAI_PAIRS", "residuals", "solve", "solve_all"]

ROT_SCALE_M = 0.1  # refine: 1 rad of rotation error weighs like 10 cm
TSAI_PAIRS = {"all": None, "opencv": OPENCV_TSAI_PAIR_ANGLES}


def solve(T_R_E, T_C_M, method, tsai_pairs="all"):
    """The solver, then ``refine`` from its answer. Two compiled programs, not one: the
    refinement (its shape depends on K only) is then compiled once for every solver.
    ``tsai_pairs``: the pose pairs Tsai solves on (``TSAI_PAIRS``)."""
    T_R_E, T_C_M = jnp.asarray(T_R_E), jnp.asarray(T_C_M)
    pa = TSAI_PAIRS[tsai_pairs] if method == "tsai" else None
    T_C_R, T_E_M, ok = _hand_eye(T_R_E, T_C_M, method=method, pair_angles=pa)
    T_C_R2, T_E_M2, ok2 = _refine(T_R_E, T_C_M, T_C_R, T_E_M, iters=20, scale=ROT_SCALE_M)
    return T_C_R, T_E_M, ok, T_C_R2, T_E_M2, ok & ok2


# The solvers and the refinement compile 4x faster without LLVM's passes (core.jit).
_hand_eye = top_level(hand_eye_unchecked, QUICK_COMPILE, ("method", "pair_angles"))
_refine = top_level(refine_unchecked, QUICK_COMPILE, ("iters",))


def _closed_forms_all(T_R_E, T_C_M, pair_angles=None):
    """Every solver of ``HAND_EYE_METHODS`` in one program (their shared checks and pose
    pairs compile once): (T_C_R (M, 4, 4), T_E_M (M, 4, 4), ok (M,))."""
    out = [
        hand_eye_unchecked(T_R_E, T_C_M, method=m, pair_angles=pair_angles if m == "tsai" else None)
        for m in HAND_EYE_METHODS
    ]
    return tuple(jnp.stack(v) for v in zip(*out))


_closed_forms = top_level(_closed_forms_all, QUICK_COMPILE, ("pair_angles",))


def solve_all(T_R_E, T_C_M, tsai_pairs="all"):
    """``solve`` for every solver of ``HAND_EYE_METHODS`` on one recording (K, 4, 4):
    the same six outputs, each with the solvers (M,) in front. Two compiled programs: the
    closed forms together, and the refinement batched over their answers."""
    T_R_E, T_C_M = jnp.asarray(T_R_E), jnp.asarray(T_C_M)
    T_C_R, T_E_M, ok = _closed_forms(T_R_E, T_C_M, pair_angles=TSAI_PAIRS[tsai_pairs])
    T_C_R2, T_E_M2, ok2 = _refine(T_R_E, T_C_M, T_C_R, T_E_M, iters=20, scale=ROT_SCALE_M)
    return T_C_R, T_E_M, ok, T_C_R2, T_E_M2, ok & ok2


def residuals(T_R_E, T_C_M, T_C_R, T_E_M):
    """Per sample: translation (m) and rotation (rad) of ``T_C_M`` against its prediction
    ``T_C_R @ T_R_E @ T_E_M``."""
    P = T_C_R @ T_R_E @ T_E_M
    dt = np.linalg.norm(P[:, :3, 3] - T_C_M[:, :3, 3], axis=-1)
    dR = np.einsum("kji,kjl->kil", P[:, :3, :3], T_C_M[:, :3, :3])
    return dt, Rotation.from_matrix(dR).magnitude()
