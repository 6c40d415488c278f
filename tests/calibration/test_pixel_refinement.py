"""Tests for squeeze_jax.calibration.pixels: hand-eye refined in pixels.

Data: simulated recordings (``squeeze_jax.testing.simulated_pixel_recording``) of a 7 x 5
inner-corner chessboard of 3 cm squares, 15 poses, the 640 x 480 camera of the design
brief with mild distortion, both setups; pixels by ``cv2.projectPoints``. Oracles:
``cv2.projectPoints`` (residuals, a finite-difference covariance, leave-one-out
predictions) and numpy statistics over repeated noise draws.

Compiled programs are shared: every unbatched fit has S = 16, N = 48 (15 samples, and 13
and 10, fall in the same bucket), and each batched program (N_REPS noise draws; leave-one-out
plus bootstrap; the one-program refine-and-validate) is built once per module.

Measured (eye-to-hand, 0.5 px noise): the empirical sd of the camera pose over 32 noise
draws over the covariance's sd, per axis, 0.73-1.31 over ten seeds of draws (this file
uses seed 3, the lowest: 0.73-1.04), the mean Mahalanobis^2 of the truth 2.1-4.6 (3
expected); pooled over the 320 draws the ratio is 0.99-1.05 and the Mahalanobis^2
3.24 / 3.09 (640 draws: 1.00-1.05, 3.15 / 3.17). sigma_px 0.49-0.50.
"""

from __future__ import annotations

import functools

import chex
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from squeeze_jax.calibration import pixels as pr
from squeeze_jax.core import se3
from squeeze_jax.testing import perturbed, simulated_pixel_recording

SETUPS = pr.SETUPS
K_POSES = 15
NOISE_PX = 0.5
N_REPS = 32
RATIO_RANGE = (0.7, 1.4)  # empirical sd / covariance sd, per axis, N_REPS draws
D2_RANGE = (1.8, 5.0)  # mean Mahalanobis^2 (3 dof) of the truth over N_REPS draws
N_BOOT = 24


def _dist12(dist):
    return np.concatenate([dist, np.zeros(12 - len(dist))])


def _data(rec):
    return pr.pad_observations(rec.observations, rec.T_R_E, T_C_M=rec.T_C_M)


def _fit(rec, data=None, *, T_fixed=None, T_moving=None, **kw):
    data = _data(rec) if data is None else data
    T_fixed = rec.T_fixed if T_fixed is None else T_fixed
    T_moving = rec.T_moving if T_moving is None else T_moving
    return pr.refine_pixels(data, T_fixed, T_moving, rec.K, rec.dist, setup=rec.setup, **kw)


def _chain(T_fixed, T_moving, T_R_E, setup):
    """T_C_M in numpy (float64), the model of the module doc."""
    if setup == "eye_to_hand":
        return np.linalg.inv(T_fixed) @ T_R_E @ T_moving
    return np.linalg.inv(T_fixed) @ np.linalg.inv(T_R_E) @ T_moving


def _cv2_residuals(rec, fit, data):
    """(S, N, 2) predicted - detected pixels through cv2.projectPoints (0 where no corner)."""
    out = np.zeros_like(data.image_points)
    for k in range(len(rec.T_R_E)):
        T = _chain(fit.T_fixed, fit.T_moving, rec.T_R_E[k], rec.setup)
        n = int(data.corner_mask[k].sum())
        rvec = cv2.Rodrigues(T[:3, :3])[0]
        uv = cv2.projectPoints(data.object_points[k, :n], rvec, T[:3, 3], fit.K, fit.dist)[0]
        out[k, :n] = uv.reshape(-1, 2) - data.image_points[k, :n]
    return out


@pytest.fixture(scope="module")
def clean():
    """Noise-free recordings, one per setup."""
    return {
        s: simulated_pixel_recording(np.random.default_rng(10 + i), K_POSES, setup=s, noise_px=0.0)
        for i, s in enumerate(SETUPS)
    }


@pytest.fixture(scope="module")
def noisy():
    """An eye-to-hand recording with 0.5 px corner noise, and its fit from the truth."""
    rec = simulated_pixel_recording(
        np.random.default_rng(1), K_POSES, setup="eye_to_hand", noise_px=NOISE_PX
    )
    return rec, _data(rec), _fit(rec)


@functools.cache
def _batched(setup):
    """The jitted twin batched over image points (noise draws): traced once per setup."""

    def f(op, ip, cm, T_R_E, w, T_f, T_m, K, d):
        return pr.refine_pixels_unchecked(op, ip, cm, T_R_E, w, T_f, T_m, K, d, setup=setup)

    return jax.jit(chex.assert_max_traces(f, n=1))


def _noise_draws(rec, data, seed, n=N_REPS):
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, NOISE_PX, (n,) + data.image_points.shape)
    return data.image_points + noise * data.corner_mask[..., None]


def _run_batched(rec, data, image_points):
    with jax.enable_x64(True):
        args = (
            data.object_points,
            image_points,
            data.corner_mask,
            data.T_R_E,
            data.sample_mask.astype(np.float64),
            rec.T_fixed,
            rec.T_moving,
            rec.K,
            _dist12(rec.dist),
        )
        out = _batched(rec.setup)(*(jnp.asarray(a) for a in args))
        return pr.PixelFit(*(np.asarray(x) for x in out))


@pytest.fixture(scope="module")
def spread(clean):
    """N_REPS noise draws on the clean eye-to-hand recording, fitted as one batch."""
    rec = clean["eye_to_hand"]
    data = _data(rec)
    return rec, data, _run_batched(rec, data, _noise_draws(rec, data, seed=3))


# --------------------------------------------------------------------------- #
# Accuracy and noise level.
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("setup", SETUPS)
def test_noise_free_recovers_truth(clean, setup):
    """From a start 1 mm / 1 deg off (both transforms) to the truth within 1e-7 m / rad."""
    rec = clean[setup]
    rng = np.random.default_rng(4)
    fit = _fit(rec, T_fixed=perturbed(rec.T_fixed, rng), T_moving=perturbed(rec.T_moving, rng))
    assert fit.valid
    chex.assert_shape([fit.T_fixed, fit.T_moving], (4, 4))
    chex.assert_shape(fit.cov, (12, 12))
    chex.assert_shape([fit.cov_camera], (6, 6))
    chex.assert_shape(fit.rms_per_sample, (16,))
    chex.assert_type([fit.T_fixed, fit.cov, fit.rms_px], np.float64)
    chex.assert_tree_all_finite(fit)
    assert np.max(np.abs(pr.camera_error(fit.T_fixed, rec.T_fixed))) < 1e-7
    assert np.max(np.abs(pr.camera_error(fit.T_moving, rec.T_moving))) < 1e-7
    assert fit.rms_px < 1e-6
    assert fit.n_coords == 2 * 35 * K_POSES and fit.n_params == 12


@pytest.mark.full
def test_noise_free_without_jit(clean):
    """The same under ``jax.disable_jit`` (op-by-op: ~10 s of kernel compiles)."""
    rec = clean["eye_to_hand"]
    rng = np.random.default_rng(4)
    with jax.disable_jit():
        fit = _fit(
            rec,
            T_fixed=perturbed(rec.T_fixed, rng),
            T_moving=perturbed(rec.T_moving, rng),
            iters=6,
            irls_rounds=1,
        )
    assert fit.valid
    assert np.max(np.abs(pr.camera_error(fit.T_fixed, rec.T_fixed))) < 1e-7
    assert np.max(np.abs(pr.camera_error(fit.T_moving, rec.T_moving))) < 1e-7


def test_noise_level(noisy):
    """0.5 px per coordinate: sigma ~ 0.5, rms (per corner) ~ 0.5 sqrt(2); both equal their
    numpy formulas on cv2.projectPoints residuals; the Huber weights ~1 on clean data."""
    rec, data, fit = noisy
    r = _cv2_residuals(rec, fit, data)
    e2 = np.sum(r**2, -1)
    np.testing.assert_allclose(fit.residuals, r, atol=1e-9)
    m = data.corner_mask
    n = 2 * m.sum()
    assert fit.rms_px == pytest.approx(np.sqrt(e2[m].mean()), rel=1e-9)
    # the Huber weights' shrinkage of the sum, for Rayleigh residual norms (scipy's quad)
    c = 1.345 * 1.4826 * np.sqrt(2 * np.log(2))
    ray = lambda e, g: g(e) * e * np.exp(-e * e / 2)  # noqa: E731
    shrink = (quad(ray, 0, c, args=(lambda e: e * e,))[0]
              + quad(ray, c, np.inf, args=(lambda e: c * e,))[0]) / 2  # fmt: skip
    assert pr.HUBER_CONSISTENCY == pytest.approx(shrink, rel=1e-9)
    sigma = np.sqrt(np.sum(fit.huber_weights * e2) / (n - 12) / shrink)
    assert fit.sigma_px == pytest.approx(sigma, rel=1e-9)
    assert 0.45 < fit.sigma_px < 0.55
    assert fit.rms_px == pytest.approx(NOISE_PX * np.sqrt(2), rel=0.1)
    per = np.sqrt(np.where(m, e2, 0).sum(1) / np.maximum(m.sum(1), 1))
    np.testing.assert_allclose(fit.rms_per_sample, per, rtol=1e-9, atol=1e-12)
    assert np.mean(fit.huber_weights[m]) > 0.97
    # Robust scale: 1.4826 median(e) = 1.745 sigma for Gaussian corners.
    assert fit.scale_px == pytest.approx(1.4826 * np.median(np.sqrt(e2[m])), rel=1e-9)


def test_analytic_jacobian(clean):
    """The refinement's chain-rule Jacobian (white box) equals forward-mode autodiff of
    the model built from the public camera model, both setups, with the intrinsics."""
    from squeeze_jax.geometry.camera_model import project_points_unchecked

    def model(theta, state, T_R_E, op, setup):
        tf, Rf, tm, Rm, kin, dist = pr.retract(theta, state, True)
        T_C_M = pr.chain(se3.make_unchecked(Rf, tf), se3.make_unchecked(Rm, tm), T_R_E, setup)
        return project_points_unchecked(pr.K_of(kin), dist, T_C_M, op)[0]

    @jax.jit
    def both(states, T_R_Es, ops):
        out = []
        for setup, state, T_R_E, op in zip(SETUPS, states, T_R_Es, ops):
            uv, _, J = pr.predict_with_jacobian(state, T_R_E, op, setup, True)
            th = jnp.zeros(21, uv.dtype)
            J_ad = jax.jacfwd(model)(th, state, T_R_E, op, setup)
            out.append((uv, model(th, state, T_R_E, op, setup), J, J_ad))
        return out

    with jax.enable_x64(True):
        args = [], [], []
        for s in SETUPS:
            rec, data = clean[s], _data(clean[s])
            state = pr.make_state(
                *(jnp.asarray(x) for x in (rec.T_fixed, rec.T_moving, rec.K)),
                jnp.asarray(_dist12(rec.dist)),
            )
            args[0].append(state)
            args[1].append(jnp.asarray(data.T_R_E))
            args[2].append(jnp.asarray(data.object_points))
        outs = both(*args)
    for s, (uv, uv_ad, J, J_ad) in zip(SETUPS, outs):
        m = _data(clean[s]).corner_mask  # padding projects far off (Z = 0): not compared
        np.testing.assert_allclose(np.asarray(uv)[m], np.asarray(uv_ad)[m], rtol=0, atol=1e-9)
        J, J_ad = np.asarray(J)[m], np.asarray(J_ad)[m]
        assert np.max(np.abs(J - J_ad) / np.max(np.abs(J_ad), axis=(0, 1))) < 1e-10


# --------------------------------------------------------------------------- #
# Uncertainty.
# --------------------------------------------------------------------------- #


def test_covariance_matches_finite_differences(noisy):
    """cov = sigma^2 (J^T W J)^-1 with J by central differences through cv2.projectPoints."""
    rec, data, fit = noisy
    from scipy.spatial.transform import Rotation

    def residuals(theta):
        Tf, Tm = fit.T_fixed.copy(), fit.T_moving.copy()
        Tf[:3, 3] += theta[:3]
        Tf[:3, :3] = Tf[:3, :3] @ Rotation.from_rotvec(theta[3:6]).as_matrix()
        Tm[:3, 3] += theta[6:9]
        Tm[:3, :3] = Tm[:3, :3] @ Rotation.from_rotvec(theta[9:12]).as_matrix()
        return _cv2_residuals(rec, fit._replace(T_fixed=Tf, T_moving=Tm), data)

    h = 1e-6
    J = np.stack([(residuals(h * e) - residuals(-h * e)) / (2 * h) for e in np.eye(12)], axis=-1)
    w = np.repeat(fit.huber_weights[..., None], 2, -1)[..., None]
    H = np.einsum("snci,snc,sncj->ij", J, w[..., 0], J)
    cov = fit.sigma_px**2 * np.linalg.inv(H)
    np.testing.assert_allclose(fit.cov, cov, rtol=1e-5, atol=1e-16)
    np.testing.assert_allclose(fit.cov_camera, cov[:6, :6], rtol=1e-5, atol=1e-16)
    np.testing.assert_allclose(fit.sd_camera, np.sqrt(np.diag(cov)[:6]), rtol=1e-5)
    assert 1 < fit.cond < 1e4


def test_covariance_matches_spread(spread):
    """The covariance's sd of the camera position and orientation against the empirical sd
    over N_REPS noise draws (numpy), per axis within RATIO_RANGE; the mean Mahalanobis^2
    of the truth near 3 (chi-square, 3 dof) for position and for orientation."""
    rec, data, fits = spread
    assert fits.valid.all()
    chex.assert_shape(fits.T_fixed, (N_REPS, 4, 4))
    chex.assert_shape(fits.cov_camera, (N_REPS, 6, 6))
    truth = np.broadcast_to(rec.T_fixed, fits.T_fixed.shape)
    err = pr.camera_error(fits.T_fixed, truth)
    ratio = err.std(0, ddof=1) / np.sqrt(np.mean(fits.sd_camera**2, 0))
    print("empirical / covariance sd:", np.round(ratio, 3))
    assert np.all((ratio > RATIO_RANGE[0]) & (ratio < RATIO_RANGE[1])), ratio
    inside, d2, in_ellipsoid = pr.camera_coverage(fits, truth)
    chex.assert_shape([inside], (N_REPS, 6))
    chex.assert_shape([d2, in_ellipsoid], (N_REPS, 2))
    print("mean Mahalanobis^2:", d2.mean(0), "inside:", inside.mean(0), in_ellipsoid.mean(0))
    assert np.all((d2.mean(0) > D2_RANGE[0]) & (d2.mean(0) < D2_RANGE[1]))
    assert np.all(np.abs(np.mean(err, 0)) < 3 * err.std(0) / np.sqrt(N_REPS))  # unbiased
    assert np.all(0.45 < fits.sigma_px) and np.all(fits.sigma_px < 0.55)
    lo_hi = pr.camera_intervals(fits)
    chex.assert_shape(lo_hi, (N_REPS, 6, 2))
    np.testing.assert_allclose(lo_hi[..., 1] - lo_hi[..., 0], 2 * pr.Z_95 * fits.sd_camera)


def _head(rec, k):
    """The recording's first k samples."""
    return rec._replace(T_R_E=rec.T_R_E[:k], observations=rec.observations[:k], T_C_M=rec.T_C_M[:k])


def test_same_bucket_compiles_once(spread, clean):
    """10 and 13 samples pad to the 15-sample shapes (S = 16, N = 48): the batched program
    is not traced again (chex), and the public path compiles nothing new."""
    rec, _, _ = spread
    for k in (10, 13):
        sub = _head(rec, k)
        data = _data(sub)
        assert data.object_points.shape == (16, 48, 3)
        fits = _run_batched(sub, data, _noise_draws(sub, data, seed=k))
        assert fits.valid.all()
        assert np.all(fits.rms_per_sample[:, k:] == 0)
    from squeeze_jax.calibration.pixels.refine import pixel_fits_jit

    _fit(clean["eye_to_hand"])
    before = pixel_fits_jit._cache_size()
    assert before >= 1
    for k in (10, 13):
        assert _fit(_head(rec, k)).valid
    assert pixel_fits_jit._cache_size() == before


def test_intrinsics_recover_perturbed_K(clean):
    """With intrinsics=True a start 0.5 % off in fx, fy, 2 px in cx, cy and 10 % in the
    distortion converges to the truth (noise-free)."""
    rec = clean["eye_to_hand"]
    K0 = rec.K.copy()
    K0[0, 0] *= 1.005
    K0[1, 1] *= 0.995
    K0[0, 2] += 2.0
    K0[1, 2] -= 2.0
    rng = np.random.default_rng(5)
    fit = pr.refine_pixels(
        _data(rec),
        perturbed(rec.T_fixed, rng),
        perturbed(rec.T_moving, rng),
        K0,
        rec.dist * 0.9,
        setup=rec.setup,
        intrinsics=True,
    )
    assert fit.valid
    chex.assert_shape(fit.cov, (21, 21))
    chex.assert_shape(fit.dist, (5,))
    assert fit.n_params == 21
    np.testing.assert_allclose(fit.K, rec.K, atol=1e-6)
    np.testing.assert_allclose(fit.dist, rec.dist, atol=1e-8)
    assert np.max(np.abs(pr.camera_error(fit.T_fixed, rec.T_fixed))) < 1e-7
    assert fit.rms_px < 1e-6
    assert fit.cond < pr.COND_LIMIT


def test_outlier_sample_is_down_weighted(noisy):
    """A mis-detected board (one sample's corners shifted by 12 px, ~15 robust scales) is
    rejected (weight 0 beyond 3 Huber thresholds) and the camera moves by < 0.1 sd from the
    fit without that sample (measured: 0.03 sd; plain Huber weights ~0.1 left it 6 sd
    off). Its per-sample rms (13 px) says which sample it is."""
    rec, data, fit = noisy
    k = 4
    bad = data._replace(image_points=data.image_points.copy())
    bad.image_points[k, data.corner_mask[k]] += np.array([12.0, -5.0])
    w = data.sample_mask.astype(float)
    w_out = w.copy()
    w_out[k] = 0.0
    ref = _fit(rec, bad, sample_weights=w_out)
    robust = _fit(rec, bad)
    hub = robust.huber_weights
    assert np.all(hub[k][data.corner_mask[k]] == 0)
    others = np.delete(np.arange(16), k)
    assert np.mean(hub[others][data.corner_mask[others]]) > 0.95
    moved = np.abs(pr.camera_error(robust.T_fixed, ref.T_fixed)) / ref.sd_camera
    print("robust fit moved by (sd):", np.round(moved, 2))
    assert np.all(moved < 0.1)
    assert robust.rms_per_sample[k] > 10
    # Leaving the sample out is what its weight 0 does: ref predicts it, 13 px off.
    assert ref.rms_per_sample[k] == pytest.approx(13.0, rel=0.1)


# --------------------------------------------------------------------------- #
# Leave-one-out and bootstrap.
# --------------------------------------------------------------------------- #


@pytest.fixture(scope="module")
def validated(noisy):
    rec, data, fit = noisy
    return pr.validate_pixels(data, fit, setup=rec.setup, n=N_BOOT, seed=2)


def test_leave_one_out(noisy, validated):
    """Sample k's leave-one-out error equals refitting without k (public refine_pixels,
    weight 0) and predicting k through cv2.projectPoints; the metric error is the mean
    3-D corner distance to k's own PnP pose (numpy)."""
    rec, data, fit = noisy
    loo, _ = validated
    chex.assert_shape([loo.rms_px, loo.target_error_m, loo.used, loo.valid], (16,))
    assert loo.valid[:K_POSES].all() and not loo.used[K_POSES:].any()
    for k in (0, 7):
        w = data.sample_mask.astype(float)
        w[k] = 0.0
        ref = _fit(rec, data, sample_weights=w)
        r = _cv2_residuals(rec, ref, data)[k, : int(data.corner_mask[k].sum())]
        assert loo.rms_px[k] == pytest.approx(np.sqrt(np.mean(np.sum(r**2, -1))), rel=1e-5)
        T_pred = _chain(ref.T_fixed, ref.T_moving, rec.T_R_E[k], rec.setup)
        P = rec.observations[k][0]
        a = P @ T_pred[:3, :3].T + T_pred[:3, 3]
        b = P @ rec.T_C_M[k, :3, :3].T + rec.T_C_M[k, :3, 3]
        d = np.linalg.norm(a - b, axis=-1).mean()
        assert loo.target_error_m[k] == pytest.approx(d, rel=1e-5)
    # A held-out sample is predicted worse than it is fitted, and within a few px.
    assert np.all(loo.rms_px[:K_POSES] > fit.rms_per_sample[:K_POSES])
    assert np.all(loo.rms_px[:K_POSES] < 2.0)
    assert np.all(loo.target_error_m[:K_POSES] < 0.01)


def test_bootstrap(noisy, validated):
    """Resampling samples: seeded multiplicities over the used samples only, every draw
    valid, percentile intervals around the estimate, and the width-ratio helper."""
    rec, data, fit = noisy
    _, boot = validated
    chex.assert_shape(boot.draws, (N_BOOT, 6))
    chex.assert_shape(boot.weights, (N_BOOT, 16))
    assert boot.valid.all()
    np.testing.assert_array_equal(boot.weights.sum(1), K_POSES)
    assert np.all(boot.weights[:, K_POSES:] == 0)
    np.testing.assert_array_equal(boot.weights, pr.bootstrap_weights(data.sample_mask, N_BOOT, 2))
    centre = np.concatenate([fit.T_fixed[:3, 3], np.zeros(3)])
    assert np.all((boot.low < centre) & (centre < boot.high))
    ratio = pr.interval_width_ratio(fit, boot)
    print("bootstrap / covariance 95 % widths:", np.round(ratio, 2))
    assert np.all((ratio > 0.3) & (ratio < 3.0))
    np.testing.assert_array_equal(
        pr.widths_disagree([1.0, 1.49, 1.51, 0.67, 0.66, np.nan]),
        [False, False, True, False, True, True],
    )


def test_refine_and_validate_one_program(noisy, validated):
    """The one-batch path gives the same fit as refine_pixels (row 0) and the same
    leave-one-out errors as validate_pixels (refits from the start, not the fit: ~1e-6)."""
    rec, data, fit = noisy
    loo_ref, _ = validated
    fit2, loo, boot = pr.refine_and_validate(
        data, rec.T_fixed, rec.T_moving, rec.K, rec.dist, setup=rec.setup, n=N_BOOT, seed=2
    )
    np.testing.assert_allclose(fit2.T_fixed, fit.T_fixed, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fit2.cov, fit.cov, rtol=1e-6, atol=1e-16)
    assert fit2.dist.shape == fit.dist.shape == (5,)
    np.testing.assert_allclose(loo.rms_px, loo_ref.rms_px, rtol=1e-5)
    np.testing.assert_allclose(loo.target_error_m, loo_ref.target_error_m, rtol=1e-5)
    assert boot.valid.all() and boot.draws.shape == (N_BOOT, 6)


# --------------------------------------------------------------------------- #
# Boundary.
# --------------------------------------------------------------------------- #


def test_boundary_errors(noisy):
    rec, data, fit = noisy
    few = pr.pad_observations(
        [(rec.observations[0][0][:5], rec.observations[0][1][:5])], rec.T_R_E[:1]
    )
    with pytest.raises(ValueError, match="10 corner coordinates for 12 unknowns"):
        _fit(rec, few)
    with pytest.raises(ValueError, match="10 corner coordinates for 21 unknowns"):
        _fit(rec, few, intrinsics=True)
    with pytest.raises(ValueError, match="setup"):
        pr.refine_pixels(data, rec.T_fixed, rec.T_moving, rec.K, rec.dist, setup="eye")
    bad = data._replace(image_points=data.image_points.copy())
    bad.image_points[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="data.image_points"):
        _fit(rec, bad)
    with pytest.raises(ValueError, match="T_fixed"):
        _fit(rec, T_fixed=rec.T_fixed * 1.01)
    with pytest.raises(ValueError, match="sample_weights: must be >= 0"):
        _fit(rec, sample_weights=-data.sample_mask.astype(float))
    w = np.ones(16)
    with pytest.raises(ValueError, match="padded or empty"):
        _fit(rec, sample_weights=w)
    skew = rec.K.copy()
    skew[0, 1] = 0.5
    with pytest.raises(ValueError, match="K"):
        pr.refine_pixels(data, rec.T_fixed, rec.T_moving, skew, rec.dist, setup=rec.setup)
    with pytest.raises(ValueError, match="tilted sensors"):
        pr.refine_pixels(
            data,
            rec.T_fixed,
            rec.T_moving,
            rec.K,
            np.r_[rec.dist, np.zeros(7), 0.01, 0.0],
            setup=rec.setup,
        )
    with pytest.raises(ValueError, match="observations"):
        pr.pad_observations(rec.observations[:3], rec.T_R_E)


def _one_axis(rec, rng, scatter):
    """Robot poses turning about one fixed axis only (plus ``scatter`` rad of others),
    with the board's corners projected (cv2, 0.5 px noise) through the truth."""
    from scipy.spatial.transform import Rotation

    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    base = rec.T_R_E_true[0]
    T_R_E, obs = [], []
    for _ in range(K_POSES):
        dR = Rotation.from_rotvec(axis * rng.uniform(-0.5, 0.5) + rng.normal(0, scatter, 3))
        T = base.copy()
        T[:3, :3] = dR.as_matrix() @ base[:3, :3]
        T[:3, 3] += rng.uniform(-0.05, 0.05, 3)
        T_C_M = _chain(rec.T_fixed, rec.T_moving, T, rec.setup)
        P = rec.observations[0][0]
        uv = cv2.projectPoints(P, cv2.Rodrigues(T_C_M[:3, :3])[0], T_C_M[:3, 3], rec.K, rec.dist)
        T_R_E.append(T)
        obs.append((P, uv[0].reshape(-1, 2) + rng.normal(0, NOISE_PX, (len(P), 2))))
    return pr.pad_observations(obs, np.array(T_R_E))


def test_degenerate_motion_set(noisy):
    """All robot poses the same, or every rotation about one axis: a clear error from the
    public function; the jitted twin only flags it (valid False, finite placeholders)."""
    rec, data, _ = noisy
    same = data._replace(T_R_E=np.broadcast_to(data.T_R_E[:1], data.T_R_E.shape).copy())
    with pytest.raises(ValueError, match="degenerate motion set"):
        _fit(rec, same)
    rng = np.random.default_rng(6)
    with pytest.raises(ValueError, match="degenerate motion set"):
        _fit(rec, _one_axis(rec, rng, 0.0))
    # Rotations about a second axis (0.05 rad scatter): well posed again.
    assert _fit(rec, _one_axis(rec, rng, 0.05)).valid
    with jax.enable_x64(True):
        out = pr.refine_pixels_unchecked(
            *(jnp.asarray(x) for x in same[:4]),
            jnp.asarray(same.sample_mask.astype(float)),
            jnp.asarray(rec.T_fixed),
            jnp.asarray(rec.T_moving),
            jnp.asarray(rec.K),
            jnp.asarray(_dist12(rec.dist)),
            setup=rec.setup,
        )
    assert not bool(out.valid)
    assert float(out.cond) >= pr.COND_LIMIT
    chex.assert_tree_all_finite([out.T_fixed, out.cov, out.residuals])
