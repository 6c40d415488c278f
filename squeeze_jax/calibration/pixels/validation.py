"""The pixel refinement's validation: leave-one-out prediction errors and the bootstrap
over samples, each a batch of refits in one compiled program (``leave_one_out``,
``bootstrap_pixels``, ``validate_pixels`` = both, ``refine_and_validate`` = the fit and
both), and the sample-weight rows they run (``loo_weights``, ``bootstrap_weights``).
"""

from __future__ import annotations

import numpy as np

from squeeze_jax.calibration.pixels.data import PixelData, check_inputs
from squeeze_jax.calibration.pixels.refine import (
    checked_start,
    raise_if_degenerate,
    refits,
    run_fits,
    trim_dist,
)
from squeeze_jax.calibration.pixels.results import LeaveOneOut, PixelBootstrap, PixelFit
from squeeze_jax.calibration.pixels.uncertainty import camera_error
from squeeze_jax.core.checks import check_int

__all__ = [
    "bootstrap_pixels",
    "bootstrap_weights",
    "leave_one_out",
    "loo_weights",
    "refine_and_validate",
    "validate_pixels",
]


def _target_error(T_pred, T_meas, op, cm):
    """(S,) mean distance (m) of each sample's corners placed by T_pred and by T_meas."""
    a = np.einsum("sij,snj->sni", T_pred[:, :3, :3], op) + T_pred[:, None, :3, 3]
    b = np.einsum("sij,snj->sni", T_meas[:, :3, :3], op) + T_meas[:, None, :3, 3]
    d = np.linalg.norm(a - b, axis=-1)
    n = np.maximum(cm.sum(-1), 1)
    return np.sum(np.where(cm, d, 0.0), -1) / n


def loo_weights(sample_weights) -> np.ndarray:
    """(S, S): row k is ``sample_weights`` (S,) with sample k left out (weight 0)."""
    w = np.asarray(sample_weights, np.float64)
    return w[None, :] * (1.0 - np.eye(len(w)))


def _loo_result(data, w, fits) -> LeaveOneOut:
    k = np.arange(len(w))
    used = w > 0
    valid = used & fits.valid
    rms = np.where(valid, fits.rms_per_sample[k, k], 0.0)
    err = _target_error(fits.T_C_M[k, k], data.T_C_M, data.object_points, data.corner_mask)
    return LeaveOneOut(rms, np.where(valid, err, 0.0), used, valid)


def bootstrap_weights(sample_weights, n: int, seed: int) -> np.ndarray:
    """(n, S) bootstrap multiplicities: each row draws the used samples (weight > 0) with
    replacement, as many draws as used samples (numpy ``default_rng(seed)``), times their
    weights."""
    w = np.asarray(sample_weights, np.float64)
    used = np.flatnonzero(w > 0)
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(len(used), np.full(len(used), 1.0 / len(used)), size=n)
    W = np.zeros((n, len(w)))
    W[:, used] = counts * w[used]
    return W


def _bootstrap_result(fit, W, fits) -> PixelBootstrap:
    T_hat = np.asarray(fit.T_fixed, np.float64)
    rot = camera_error(np.broadcast_to(T_hat, fits.T_fixed.shape), fits.T_fixed)[:, 3:]
    draws = np.concatenate([fits.T_fixed[:, :3, 3], rot], axis=-1)
    good = draws[fits.valid]
    if len(good) >= 2:
        low, high = np.percentile(good, [2.5, 97.5], axis=0)
        sd = good.std(axis=0, ddof=1)
    else:
        low = high = sd = np.full(6, np.nan)
    return PixelBootstrap(draws, fits.valid, low, high, sd, W)


def leave_one_out(
    data: PixelData,
    fit: PixelFit,
    *,
    setup: str,
    sample_weights=None,
    intrinsics: bool = False,
    robust: bool = True,
    iters: int = 4,
    irls_rounds: int = 3,
) -> LeaveOneOut:
    """Leave-one-out prediction errors: for every used sample k, the calibration refit
    without k (started from ``fit``, the full fit's ``PixelFit``) predicts k's corners.

    Returns a ``LeaveOneOut``: per sample the rms px of k's detected corners against their
    prediction, and the mean 3-D distance (m) between k's corners placed by the predicted
    ``T_C_M_k`` and by its own measured pose ``data.T_C_M[k]`` (PnP; meaningless where
    ``pad_observations`` was given none). All S refits run as one batch; 0 where not
    ``valid`` (the refit is invalid, e.g. degenerate without k) or not ``used``. Other
    arguments as ``refine_pixels`` (fewer iterations: the refits start at the solution).
    """
    data, w = check_inputs(data, sample_weights, setup, intrinsics, robust, iters, irls_rounds)
    fits = refits(data, fit, loo_weights(w), setup, intrinsics, robust, iters, irls_rounds)
    return _loo_result(data, w, fits)


def bootstrap_pixels(
    data: PixelData,
    fit: PixelFit,
    *,
    setup: str,
    n: int = 200,
    seed: int = 0,
    sample_weights=None,
    intrinsics: bool = False,
    robust: bool = True,
    iters: int = 4,
    irls_rounds: int = 3,
) -> PixelBootstrap:
    """Bootstrap over *samples*: ``n`` resamples of the used samples (``bootstrap_weights``),
    each refit from ``fit`` (the full fit) in one batch. Returns a ``PixelBootstrap``: the
    camera-pose draws (n, 6) [position t_b (m), rotation vector of R_hat^T R_b (rad)],
    their validity and the 2.5 / 97.5 percentiles and sd of the valid draws (per axis).
    ``interval_width_ratio`` compares them with the covariance. Arguments as
    ``leave_one_out``; ``n`` >= 2, ``seed`` an int >= 0.
    """
    n = check_int("n", n, minimum=2)
    seed = check_int("seed", seed, minimum=0)
    data, w = check_inputs(data, sample_weights, setup, intrinsics, robust, iters, irls_rounds)
    W = bootstrap_weights(w, n, seed)
    fits = refits(data, fit, W, setup, intrinsics, robust, iters, irls_rounds)
    return _bootstrap_result(fit, W, fits)


def validate_pixels(
    data: PixelData,
    fit: PixelFit,
    *,
    setup: str,
    n: int = 200,
    seed: int = 0,
    sample_weights=None,
    intrinsics: bool = False,
    robust: bool = True,
    iters: int = 4,
    irls_rounds: int = 3,
) -> tuple[LeaveOneOut, PixelBootstrap]:
    """``leave_one_out`` and ``bootstrap_pixels`` (same arguments) as one batch of S + n
    refits: one compiled program instead of two (a compile costs seconds on a CPU)."""
    n = check_int("n", n, minimum=2)
    seed = check_int("seed", seed, minimum=0)
    data, w = check_inputs(data, sample_weights, setup, intrinsics, robust, iters, irls_rounds)
    S = len(w)
    Wb = bootstrap_weights(w, n, seed)
    W = np.concatenate([loo_weights(w), Wb])
    fits = refits(data, fit, W, setup, intrinsics, robust, iters, irls_rounds)
    loo = _loo_result(data, w, PixelFit(*(x[:S] for x in fits)))
    boot = _bootstrap_result(fit, Wb, PixelFit(*(x[S:] for x in fits)))
    return loo, boot


def refine_and_validate(
    data: PixelData,
    T_fixed,
    T_moving,
    K,
    dist=None,
    *,
    setup: str,
    n: int = 200,
    seed: int = 0,
    sample_weights=None,
    intrinsics: bool = False,
    robust: bool = True,
    iters: int = 8,
    irls_rounds: int = 4,
) -> tuple[PixelFit, LeaveOneOut, PixelBootstrap]:
    """``refine_pixels``, ``leave_one_out`` and ``bootstrap_pixels`` as one batch of
    1 + S + n fits, every one started from ``T_fixed`` / ``T_moving`` with the full fit's
    iterations: one compiled program instead of two. Measured on this project's 2 CPU
    cores (shared, load ~4.5), 15 samples of 35 corners, n = 200, fresh processes: 19.0 s
    (CPU 17.4 s) against 21.7 s (CPU 20.3 s) for ``refine_pixels`` + ``validate_pixels``,
    almost all compile; with the programs already compiled, 4.6 s against 2.4 s (the
    refits here start from the start, not from the solution).
    Arguments and errors as ``refine_pixels``; returns ``(fit, loo, boot)``.
    """
    n = check_int("n", n, minimum=2)
    seed = check_int("seed", seed, minimum=0)
    data, w, start, n_dist = checked_start(
        data, T_fixed, T_moving, K, dist, sample_weights, setup, intrinsics, robust, iters,
        irls_rounds
    )  # fmt: skip
    S = len(w)
    Wb = bootstrap_weights(w, n, seed)
    W = np.concatenate([w[None], loo_weights(w), Wb])
    fits = run_fits(data, W, *start, setup, intrinsics, robust, iters, irls_rounds)
    fit = trim_dist(PixelFit(*(x[0] for x in fits)), n_dist)
    raise_if_degenerate(fit, intrinsics)
    loo = _loo_result(data, w, PixelFit(*(x[1 : S + 1] for x in fits)))
    boot = _bootstrap_result(fit, Wb, PixelFit(*(x[S + 1 :] for x in fits)))
    return fit, loo, boot
