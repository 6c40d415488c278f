"""The pixel refinement's uncertainty: camera-pose errors, intervals and coverage
(jittable, batched), and the comparison of the covariance with the bootstrap.

Uncertainty (Hartley & Zisserman, "Multiple View Geometry", 2nd ed., sec. 5.2.3 and A6.4;
Gauss-Newton covariance at the solution, computed by ``solve``): ``sigma^2 = sum(w r^2) /
(n_coords - n_params) / HUBER_CONSISTENCY`` over every used corner coordinate (w: sample
weight x Huber weight; ``model.huber_consistency`` undoes the weights' shrinkage of the
sum for Gaussian corners), and ``cov = sigma^2 (J^T W J)^-1`` over all parameters;
``cov_camera`` its 6x6 camera block [position (m), orientation (rad)].
``camera_intervals`` gives the per-axis 95 % intervals (+-1.96 sd) and ``camera_coverage``
the per-axis and 95 % ellipsoid tests (Mahalanobis^2 of position and orientation
separately against ``CHI2_3DOF_95``) of a known truth; ``interval_width_ratio`` and
``widths_disagree`` compare the covariance's widths with the bootstrap's. Measured
(simulated 7 x 5 chessboard, 15 poses, 0.5 px; ``tests/calibration/
test_pixel_refinement.py``): the covariance's sd over the empirical sd of 256 noise draws,
per camera axis, 0.97-1.10 on three recordings (mean Mahalanobis^2 3.05-3.5 for 3); the
bootstrap's 95 % widths over the covariance's, median 0.93-1.13 per axis over 12
recordings but 0.56-1.78 for single recordings at 15 samples (a third flagged by
``widths_disagree`` at 1.5x), 0.70-1.26 at 30 samples (none flagged).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.pixels.results import PixelBootstrap, PixelFit
from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_real, is_concrete
from squeeze_jax.core.jit import QUICK_COMPILE, top_level
from squeeze_jax.core.linalg import solve3

__all__ = [
    "CHI2_3DOF_95",
    "Z_95",
    "camera_coverage",
    "camera_error",
    "camera_intervals",
    "interval_width_ratio",
    "widths_disagree",
]

CHI2_3DOF_95 = 7.814727903251178  # scipy.stats.chi2.ppf(0.95, 3)
Z_95 = 1.959963984540054  # scipy.stats.norm.ppf(0.975)


def _float64_when_concrete(f):
    """Run ``f`` in float64, as one compiled program, and return numpy when no argument is
    traced (a user's numpy ``PixelFit``); under ``jit`` / ``vmap`` it follows the input
    dtype. (Op by op, the ~40 small programs it takes compiled in 2 s.)"""
    compiled = top_level(f, QUICK_COMPILE)

    @functools.wraps(f)
    def wrapped(*args, **kwargs):
        if not is_concrete(args, kwargs):
            return f(*args, **kwargs)
        with jax.enable_x64(True):
            args, kwargs = jax.tree_util.tree_map(
                lambda x: jnp.asarray(x) if isinstance(x, np.ndarray | jax.Array) else x,
                (args, kwargs),
            )
            return jax.tree_util.tree_map(np.asarray, compiled(*args, **kwargs))

    return wrapped


@_float64_when_concrete
def camera_error(T_est, T_ref):
    """(..., 6): ``[t_ref - t_est (m), log(R_est^T R_ref) (rad)]``, the reference pose in
    the parameters of the estimate (``T_est``, ``T_ref`` (..., 4, 4)). No checks."""
    dt = T_ref[..., :3, 3] - T_est[..., :3, 3]
    w = se3.log_so3_unchecked(jnp.swapaxes(T_est[..., :3, :3], -1, -2) @ T_ref[..., :3, :3])
    return jnp.concatenate([dt, w], axis=-1)


@_float64_when_concrete
def camera_intervals(fit: PixelFit, z: float = Z_95):
    """Per-axis intervals (..., 6, 2) ``[low, high]``: the camera position ``t +- z sd``
    (m) and the orientation's rotation vector about the estimate ``0 +- z sd`` (rad)."""
    centre = jnp.concatenate(
        [fit.T_fixed[..., :3, 3], jnp.zeros_like(fit.T_fixed[..., :3, 3])], axis=-1
    )
    half = z * fit.sd_camera
    return jnp.stack([centre - half, centre + half], axis=-1)


def _mahalanobis2(C, e):
    return jnp.dot(e, solve3(C, e))


@_float64_when_concrete
def camera_coverage(fit: PixelFit, T_true, z: float = Z_95, chi2: float = CHI2_3DOF_95):
    """Does the error bar hold a known truth? ``(inside (..., 6), d2 (..., 2),
    inside_ellipsoid (..., 2))``: per axis ``|error| <= z sd``; the Mahalanobis^2 of the
    position error and of the orientation error (``camera_error``) under their 3x3 blocks of
    ``cov_camera``, and whether each is <= ``chi2`` (the 95 % ellipsoid). Jittable."""
    e = camera_error(fit.T_fixed, T_true)
    inside = jnp.abs(e) <= z * fit.sd_camera
    C = fit.cov_camera
    d2 = jnp.stack(
        [
            jnp.vectorize(_mahalanobis2, signature="(a,a),(a)->()")(C[..., :3, :3], e[..., :3]),
            jnp.vectorize(_mahalanobis2, signature="(a,a),(a)->()")(C[..., 3:, 3:], e[..., 3:]),
        ],
        axis=-1,
    )
    d2 = jnp.where(jnp.isfinite(d2), d2, jnp.inf)
    return inside, d2, d2 <= chi2


def interval_width_ratio(fit: PixelFit, boot: PixelBootstrap) -> np.ndarray:
    """(6,) the bootstrap's 95 % percentile width over the covariance's (2 x 1.96 sd), per
    axis of the camera pose [position, orientation]."""
    sd = np.asarray(fit.sd_camera, np.float64)
    return (np.asarray(boot.high) - np.asarray(boot.low)) / (2.0 * Z_95 * sd)


def widths_disagree(ratio, factor: float = 1.5) -> np.ndarray:
    """(...) bool per axis: the two interval widths differ by more than ``factor`` either
    way (``ratio`` from ``interval_width_ratio``; NaN counts as a disagreement)."""
    factor = check_real("factor", factor, positive=True)
    r = np.asarray(ratio, np.float64)
    return ~((r <= factor) & (r >= 1.0 / factor))
