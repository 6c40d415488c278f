"""The pixel refinement's results: ``PixelFit`` (a fit), ``LeaveOneOut`` and
``PixelBootstrap`` (its validation).

Reported numbers: ``sigma_px`` is per pixel coordinate (the sigma of the covariance);
``rms_px`` and ``rms_per_sample`` are rms corner residual *norms* (OpenCV's and
``recorded.gate.reprojection``'s convention), so Gaussian noise of 0.5 px per coordinate
gives sigma ~ 0.5 and rms ~ 0.7.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

__all__ = ["LeaveOneOut", "PixelBootstrap", "PixelFit"]


class PixelFit(NamedTuple):
    """The result of ``refine_pixels``. P = ``n_params`` (12, or 21 with intrinsics)."""

    T_fixed: jax.Array  # (4, 4) T_R_C (eye-to-hand) or T_E_C (eye-in-hand)
    T_moving: jax.Array  # (4, 4) T_E_M (eye-to-hand) or T_R_M (eye-in-hand)
    K: jax.Array  # (3, 3) intrinsics (refined with intrinsics=True, else as given)
    dist: jax.Array  # (D,) distortion (12 terms from the jitted twin)
    sigma_px: (
        jax.Array
    )  # () noise level per pixel coordinate, sqrt(sum w r^2 / (n - P) / HUBER_CONSISTENCY)
    rms_px: jax.Array  # () rms of the used corners' residual norms (px, unweighted)
    rms_per_sample: jax.Array  # (S,) rms px of each sample's corners (also unused samples)
    cov: jax.Array  # (P, P) covariance of the parameters (PARAM_NAMES order)
    cov_camera: jax.Array  # (6, 6) [position (m), orientation (rad)] block
    sd_camera: jax.Array  # (6,) its standard deviations
    valid: jax.Array  # () bool
    n_coords: jax.Array  # () used corner coordinates (2 per corner, x sample weight)
    n_params: jax.Array  # () P
    cond: jax.Array  # () condition number of the equilibrated normal matrix
    scale_px: jax.Array  # () the robust scale s = 1.4826 median(e) at the solution
    residuals: jax.Array  # (S, N, 2) px, predicted - detected (0 where no corner)
    huber_weights: jax.Array  # (S, N) the robust weights at the solution (0: unused, rejected)
    T_C_M: jax.Array  # (S, 4, 4) the target poses predicted through the calibrated chain


class LeaveOneOut(NamedTuple):
    """Leave-one-out prediction errors (``leave_one_out``); 0 where not ``valid``."""

    rms_px: np.ndarray  # (S,) rms px of sample k's corners predicted without sample k
    target_error_m: np.ndarray  # (S,) mean 3-D corner distance, predicted vs measured T_C_M_k
    used: np.ndarray  # (S,) bool, sample k was used (and so left out once)
    valid: np.ndarray  # (S,) bool, the fit without sample k is valid


class PixelBootstrap(NamedTuple):
    """Bootstrap of the camera pose over resampled *samples* (``bootstrap_pixels``)."""

    draws: np.ndarray  # (B, 6) [position (m), rotation vector of R_hat^T R_b (rad)]
    valid: np.ndarray  # (B,) bool, the resample's fit is valid
    low: np.ndarray  # (6,) 2.5th percentile of the valid draws
    high: np.ndarray  # (6,) 97.5th percentile
    sd: np.ndarray  # (6,) standard deviation of the valid draws
    weights: np.ndarray  # (B, S) the multiplicities drawn
