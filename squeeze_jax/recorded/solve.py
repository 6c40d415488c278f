"""One hand-eye solver on a recording, refined, and the per-sample residuals it leaves."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from squeeze_jax.calibration.methods import OPENCV_TSAI_PAIR_ANGLES, hand_eye_unchecked
from squeeze_jax.calibration.refinement import refine_unchecked

__all__ = ["ROT_SCALE_M", "TSAI_PAIRS", "residuals", "solve"]

ROT_SCALE_M = 0.1  # refine: 1 rad of rotation error weighs like 10 cm
TSAI_PAIRS = {"all": None, "opencv": OPENCV_TSAI_PAIR_ANGLES}


def solve(T_R_E, T_C_M, method, tsai_pairs="all"):
    """The solver, then ``refine`` from its answer. Two compiled programs, not one: the
    refinement (its shape depends on K only) is then compiled once for every solver.
    ``tsai_pairs``: the pose pairs Tsai solves on (``TSAI_PAIRS``)."""
    T_R_E, T_C_M = jnp.asarray(T_R_E), jnp.asarray(T_C_M)
    pa = TSAI_PAIRS[tsai_pairs] if method == "tsai" else None
    T_C_R, T_E_M, ok = hand_eye_unchecked(T_R_E, T_C_M, method=method, pair_angles=pa)
    T_C_R2, T_E_M2, ok2 = refine_unchecked(T_R_E, T_C_M, T_C_R, T_E_M, iters=20, scale=ROT_SCALE_M)
    return T_C_R, T_E_M, ok, T_C_R2, T_E_M2, ok & ok2


def residuals(T_R_E, T_C_M, T_C_R, T_E_M):
    """Per sample: translation (m) and rotation (rad) of ``T_C_M`` against its prediction
    ``T_C_R @ T_R_E @ T_E_M``."""
    P = T_C_R @ T_R_E @ T_E_M
    dt = np.linalg.norm(P[:, :3, 3] - T_C_M[:, :3, 3], axis=-1)
    dR = np.einsum("kji,kjl->kil", P[:, :3, :3], T_C_M[:, :3, :3])
    return dt, Rotation.from_matrix(dR).magnitude()
