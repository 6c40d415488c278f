"""The recording refined in pixels: every detected target corner of every image, jointly.

``refine_recording_pixels`` takes a recording's detections (``Measurements.observations``),
the intrinsics and a start (the pose-space calibration of ``calibrate_recording``) and runs
``squeeze_jax.calibration.pixels``:

1. the joint Levenberg-Marquardt refinement of both hand-eye transforms (and, with
   ``intrinsics``, fx fy cx cy k1 k2 p1 p2 k3) on the corners' reprojection error, with a
   robust loss whose scale comes from the residuals;
2. a consensus step in pixels: while the sample with the largest reprojection rms is
   beyond ``max(median + k * 1.4826 * MAD, floor_px)`` of the others (at most
   ``max_dropped`` of the samples), it is dropped with its reason (corners mis-ordered, a
   mis-detected board) and the rest refit;
3. the error bar: the camera pose's 6x6 covariance from the Gauss-Newton normal matrix with
   the noise level estimated from the residuals, its per-axis 95 % intervals and 95 %
   ellipsoids; a bootstrap over *samples* as a second opinion (flagged where the two widths
   differ by more than ``disagree_factor``); and leave-one-out prediction errors (each
   sample's corners predicted by the calibration without it: rms px, and mm at the target).

The result is a plain dict (JSON-ready: lists and floats), ``Calibration.pixels``.
"""

from __future__ import annotations

import numpy as np

from squeeze_jax.calibration.pixels import (
    CHI2_3DOF_95,
    PARAM_NAMES,
    camera_intervals,
    compile_ahead,
    interval_width_ratio,
    pad_observations,
    refine_pixels,
    validate_pixels,
    widths_disagree,
)

__all__ = [
    "PixelRefinementError",
    "compile_recording_pixels",
    "ellipsoid",
    "refine_recording_pixels",
]

_AXES = ("x", "y", "z")


class PixelRefinementError(ValueError):
    """The recording cannot be refined in pixels; the message says why."""


def ellipsoid(C, chi2: float = CHI2_3DOF_95) -> dict:
    """The 95 % ellipsoid ``e^T C^-1 e <= chi2`` of a 3x3 covariance: semi-axes (the
    square roots of ``chi2`` times C's eigenvalues, largest first) and their unit
    directions (rows)."""
    vals, vecs = np.linalg.eigh(np.asarray(C, np.float64))
    order = np.argsort(vals)[::-1]
    return {
        "semi_axes": np.sqrt(chi2 * np.clip(vals[order], 0, None)).tolist(),
        "directions": vecs[:, order].T.round(9).tolist(),
        "chi2": float(chi2),
    }


def _limit(x, k):
    med = np.median(x)
    return float(med + k * 1.4826 * np.median(np.abs(x - med)))


def _pnp(observations, K, dist, T_start):
    """Each sample's target pose by ``cv2.solvePnP`` (iterative, from ``T_start``)."""
    import cv2

    out = np.array(T_start, np.float64)
    for k, (P, uv) in enumerate(observations):
        rvec = cv2.Rodrigues(out[k, :3, :3])[0]
        t = out[k, :3, 3].copy()
        ok, rvec, tvec = cv2.solvePnP(
            P, uv, K, dist, rvec, t, useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE
        )
        if ok:
            out[k, :3, :3], out[k, :3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return out


def _recommended(iv, boot, wider: bool) -> dict:
    """The 95 % intervals a user should read: the covariance's, unless the bootstrap over
    samples is wider by more than the factor on some axis (``wider``): the noise model
    does not hold (robot error, correlated corner error), the covariance is too narrow, and
    the bootstrap's are given instead. A narrower bootstrap (a noisy one: 15 samples
    resampled) never narrows the interval."""
    if not wider:
        return {"t_m": iv[:3].tolist(), "r_rad": iv[3:].tolist(), "level": 0.95,
                "source": "covariance"}  # fmt: skip
    lo_hi = np.stack([boot.low, boot.high], -1)
    return {"t_m": lo_hi[:3].tolist(), "r_rad": lo_hi[3:].tolist(), "level": 0.95,
            "source": "bootstrap"}  # fmt: skip


def compile_recording_pixels(T_R_E, observations, *, setup, intrinsics=False, bootstrap=200):
    """Start compiling ``refine_recording_pixels``'s fits for these samples in a background
    thread (``calibration.pixels.compile_ahead``): the fit and the S + ``bootstrap`` refits
    of its validation. Returns the thread, or None where the samples cannot be padded
    (``refine_recording_pixels`` then says why)."""
    if any(o is None for o in observations):
        return None
    try:
        data = pad_observations(list(observations), np.asarray(T_R_E, np.float64))
    except ValueError:
        return None
    S = int(np.asarray(data.sample_mask).shape[0])
    # refine_pixels' fit, and validate_pixels' S + bootstrap refits (validation's defaults)
    jobs = ((None, 8, 4), (S + bootstrap, 4, 3))
    return compile_ahead(data, setup=setup, intrinsics=intrinsics, jobs=jobs)


def refine_recording_pixels(
    T_R_E,
    T_C_M,
    observations,
    K,
    dist,
    *,
    setup: str,
    T_fixed,
    T_moving,
    names,
    intrinsics: bool = False,
    bootstrap: int = 200,
    seed: int = 0,
    consensus_k: float = 4.0,
    floor_px: float = 1.0,
    max_dropped: float = 1 / 3,
    min_samples: int = 4,
    disagree_factor: float = 1.5,
    image_size=None,
    flag_rms_frac: float = 1e-3,
) -> tuple[dict, list]:
    """Refine the calibration ``(T_fixed, T_moving)`` of K samples in pixels.

    ``T_R_E`` (K, 4, 4) robot poses, ``T_C_M`` (K, 4, 4) each sample's own target pose
    (PnP; for the leave-one-out error in mm), ``observations`` per sample ``(object_points
    (n, 3) m in M, image_points (n, 2) px)``, ``K`` (3, 3), ``dist`` OpenCV's vector;
    ``setup`` as in ``calibrate_recording``; ``names`` the samples' names. A reprojection
    rms above ``flag_rms_frac`` of the image diagonal (``image_size`` (width, height);
    1 px without it) is flagged: sub-pixel corners, intrinsics that fit and an accurate
    robot leave less (0.7 px for 0.5 px corner noise in a 640 x 480 image, 0.8 px there
    being the limit; fx 2 % off gives 1.2 px).

    Returns ``(result, dropped)``: ``result`` the JSON-ready dict (``T_fixed``,
    ``T_moving``, ``K``, ``dist``, ``used``, ``rms_px``, ``sigma_px``,
    ``per_sample_rms_px``, ``covariance`` (6x6, [position m, orientation rad]), ``sd``,
    ``intervals``, ``ellipsoid``, ``bootstrap``, ``leave_one_out``, ``cond``, ``flags``)
    and ``dropped`` the samples the pixel consensus step left out, each ``{"sample",
    "reason"}``. Raises ``PixelRefinementError`` when a sample has no observations, when
    there are fewer corner coordinates than unknowns or the motion set is degenerate, or
    when the consensus step would drop more than ``max_dropped`` of the samples.
    """
    names = [str(n) for n in names]
    if any(o is None for o in observations):
        missing = [n for n, o in zip(names, observations) if o is None]
        raise PixelRefinementError(
            f"samples {missing} have no detected corners (their target pose was given, not "
            "measured in an image): refine in pose space (--refine pose)"
        )
    T_R_E = np.asarray(T_R_E, np.float64)
    T_C_M = np.asarray(T_C_M, np.float64)
    data = pad_observations(list(observations), T_R_E, T_C_M=T_C_M)
    S = int(np.asarray(data.sample_mask).shape[0])
    N = len(names)
    w = np.zeros(S)
    w[:N] = 1.0
    common = dict(setup=setup, intrinsics=intrinsics)
    try:
        fit = refine_pixels(data, T_fixed, T_moving, K, dist, sample_weights=w, **common)
    except ValueError as e:
        raise PixelRefinementError(str(e)) from None
    dropped = []
    budget = int(np.floor(max_dropped * N))
    while True:
        rms = np.asarray(fit.rms_per_sample)[:N]
        used = np.flatnonzero(w[:N] > 0)
        if len(used) <= min_samples:
            break
        worst = used[int(np.argmax(rms[used]))]
        others = used[used != worst]
        lim = max(_limit(rms[others], consensus_k), floor_px)
        if rms[worst] <= lim:
            break
        if len(dropped) >= budget:
            raise PixelRefinementError(
                f"the pixel consensus step would drop more than {len(dropped)} of the {N} "
                f"samples (sample {names[worst]} still at {rms[worst]:.1f} px against the "
                f"rest's {lim:.1f} px): the corners do not fit one hand-eye model; check the "
                "intrinsics and the target's definition"
            )
        dropped.append(
            {
                "sample": names[worst],
                "reason": f"reprojection rms {rms[worst]:.1f} px beyond the rest's limit "
                f"{lim:.1f} px (corners mis-ordered or a mis-detected board?)",
            }
        )
        w[worst] = 0.0
        fit = refine_pixels(
            data, fit.T_fixed, fit.T_moving, fit.K, fit.dist, sample_weights=w, **common
        )
    if intrinsics:  # the leave-one-out error in mm is against PnP with the refined camera
        T_C_M = _pnp(observations, np.asarray(fit.K), np.asarray(fit.dist), T_C_M)
        data = pad_observations(list(observations), T_R_E, T_C_M=T_C_M)
    loo, boot = validate_pixels(data, fit, n=bootstrap, seed=seed, sample_weights=w, **common)
    used = np.flatnonzero(w[:N] > 0)
    iv = np.asarray(camera_intervals(fit))
    C = np.asarray(fit.cov_camera)
    ratio = interval_width_ratio(fit, boot)
    disagree = widths_disagree(ratio, disagree_factor)
    rms_loo = np.asarray(loo.rms_px)[used]
    mm_loo = 1e3 * np.asarray(loo.target_error_m)[used]
    flags = []
    rms_px = float(fit.rms_px)
    limit_px = 1.0 if image_size is None else flag_rms_frac * float(np.hypot(*image_size))
    if rms_px > limit_px:
        flags.append(
            f"reprojection rms {rms_px:.2f} px is large (sub-pixel corners, intrinsics that "
            f"fit and an accurate robot leave under {limit_px:.1f} px here): check the "
            "intrinsics and distortion, or refine them (--refine-intrinsics), and the "
            "robot's accuracy"
        )
    if disagree.any():
        axes = [
            f"{'position' if i < 3 else 'orientation'} {_AXES[i % 3]} ({ratio[i]:.2f}x)"
            for i in np.flatnonzero(disagree)
        ]
        flags.append(
            "the bootstrap's and the covariance's 95 % widths differ by more than "
            f"{disagree_factor:g}x on {', '.join(axes)}: the noise model (independent corner "
            "noise, an exact robot) may not hold; where the bootstrap is wider, the "
            "intervals given are the bootstrap's"
        )
    n_dist = len(np.asarray(dist).ravel())
    result = {
        "T_fixed": np.asarray(fit.T_fixed),
        "T_moving": np.asarray(fit.T_moving),
        "K": np.asarray(fit.K).round(9).tolist(),
        "dist": np.asarray(fit.dist).ravel()[:n_dist].round(12).tolist(),
        "intrinsics_refined": bool(intrinsics),
        "used": [names[i] for i in used],
        "rms_px": rms_px,
        "sigma_px": float(fit.sigma_px),
        "per_sample_rms_px": dict(zip(names, np.asarray(fit.rms_per_sample)[:N].round(4).tolist())),
        "covariance": C.tolist(),
        "covariance_order": list(PARAM_NAMES[:6]),
        "sd": np.asarray(fit.sd_camera).tolist(),
        "intervals": _recommended(iv, boot, bool(np.any(np.asarray(ratio) > disagree_factor))),
        "covariance_intervals": {"t_m": iv[:3].tolist(), "r_rad": iv[3:].tolist()},
        "ellipsoid": {"t_m": ellipsoid(C[:3, :3]), "r_rad": ellipsoid(C[3:, 3:])},
        "bootstrap": {
            "t_m": np.stack([boot.low[:3], boot.high[:3]], -1).tolist(),
            "r_rad": np.stack([boot.low[3:], boot.high[3:]], -1).tolist(),
            "n": int(np.sum(boot.valid)),
            "of": int(bootstrap),
            "width_ratio": np.asarray(ratio).round(4).tolist(),
            "disagree": bool(disagree.any()),
            "factor": float(disagree_factor),
        },
        "leave_one_out": {
            "samples": [names[i] for i in used],
            "rms_px": rms_loo.round(4).tolist(),
            "target_mm": mm_loo.round(4).tolist(),
            "rms_px_mean": float(np.mean(rms_loo)),
            "target_mm_mean": float(np.mean(mm_loo)),
            "target_mm_sd": float(np.std(mm_loo)),
        },
        "cond": float(fit.cond),
        "n_coords": int(fit.n_coords),
        "n_params": int(fit.n_params),
        "flags": flags,
    }
    return result, dropped
