"""The pixel refinement at the boundary: ``refine_pixels`` (checked, float64, numpy out)
and the steps it shares with ``validation``: the checked start (``checked_start``), a
batch of fits in float64 (``run_fits``, ``refits``), the returned distortion's length
(``trim_dist``) and the degenerate-motion error (``raise_if_degenerate``).
"""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.pixels.data import PixelData, check_camera, check_inputs, check_pose
from squeeze_jax.calibration.pixels.model import COND_LIMIT, n_params
from squeeze_jax.calibration.pixels.results import PixelFit
from squeeze_jax.calibration.pixels.solve import refine_pixels_unchecked
from squeeze_jax.core.jit import LOOP_EMITTERS, top_level

__all__ = [
    "checked_start",
    "compile_ahead",
    "pixel_fits_jit",
    "raise_if_degenerate",
    "refine_pixels",
    "refits",
    "run_fits",
    "trim_dist",
]


def trim_dist(fit: PixelFit, n_dist: int) -> PixelFit:
    """``fit`` with its 12-term dist cut (or zero-extended) to ``n_dist`` terms."""
    dist = fit.dist
    if n_dist > 12:
        dist = np.concatenate([dist, np.zeros(dist.shape[:-1] + (n_dist - 12,))], axis=-1)
    return fit._replace(dist=dist[..., :n_dist])


def refine_pixels(
    data: PixelData,
    T_fixed,
    T_moving,
    K,
    dist=None,
    *,
    setup: str,
    sample_weights=None,
    intrinsics: bool = False,
    robust: bool = True,
    iters: int = 8,
    irls_rounds: int = 4,
) -> PixelFit:
    """Refine a hand-eye calibration on the target corners' reprojection error.

    ``data`` from ``pad_observations``; the starts ``T_fixed`` (T_R_C eye-to-hand, T_E_C
    eye-in-hand) and ``T_moving`` (T_E_M / T_R_M) (4, 4), e.g. an AX=XB solution
    (``sj.hand_eye``); ``K`` (3, 3) and ``dist`` (D,), D in ``DIST_LENGTHS``, OpenCV's
    camera model; ``setup`` in ``SETUPS``; ``sample_weights`` (S,) (default: the sample
    mask; 0 leaves a sample out, an integer m counts it m times). With ``intrinsics`` the
    fit refines fx, fy, cx, cy, k1, k2, p1, p2, k3 too. ``iters`` LM iterations in each of
    ``irls_rounds`` Huber re-weighting rounds (``robust=False``: plain least squares).

    Returns a ``PixelFit`` of numpy float64 arrays (``dist`` as long as given, at least 5
    terms with ``intrinsics``). ``valid`` may still be False (a used corner behind the
    camera at the solution, or non-finite arithmetic). Raises ``ValueError`` naming the
    argument for bad input (shapes, NaN/inf, non-rigid poses, negative weights or weight
    on padding, skewed K, tilted sensor), for fewer used corner coordinates than unknowns
    (``"N corner coordinates for P unknowns"``) and for a degenerate motion set (the
    normal matrix singular or ill-conditioned, e.g. all poses the same or every rotation
    about one axis).
    """
    data, w, start, n_dist = checked_start(
        data, T_fixed, T_moving, K, dist, sample_weights, setup, intrinsics, robust, iters,
        irls_rounds
    )  # fmt: skip
    fit = run_fits(data, w, *start, setup, intrinsics, robust, iters, irls_rounds)
    fit = trim_dist(fit, n_dist)
    raise_if_degenerate(fit, intrinsics)
    return fit


def checked_start(
    data, T_fixed, T_moving, K, dist, sample_weights, setup, intrinsics, robust, iters,
    irls_rounds
):  # fmt: skip
    """The boundary checks of ``refine_pixels``: (data, w, (T_fixed, T_moving, K, dist12),
    the length of the returned dist)."""
    data, w = check_inputs(data, sample_weights, setup, intrinsics, robust, iters, irls_rounds)
    T_fixed = check_pose("T_fixed", T_fixed)
    T_moving = check_pose("T_moving", T_moving)
    K, dist12, n_dist = check_camera(K, dist, intrinsics)
    P = n_params(intrinsics)
    n_coords = int(round(2 * np.sum(w[:, None] * data.corner_mask)))
    if n_coords <= P:
        raise ValueError(
            f"{n_coords} corner coordinates for {P} unknowns: the fit needs more than {P} "
            "(detect more corners or record more samples)"
        )
    return data, w, (T_fixed, T_moving, K, dist12), n_dist


def raise_if_degenerate(fit, intrinsics):
    if not fit.cond < COND_LIMIT:
        raise ValueError(
            "degenerate motion set: the normal matrix of the camera and target poses"
            + (" and the intrinsics" if intrinsics else "")
            + f" is singular or ill-conditioned (cond {fit.cond:.3g} >= {COND_LIMIT:g}); "
            "the samples do not determine the camera pose (all robot poses alike, or every "
            "rotation about one axis?): record rotations about at least two different axes"
        )


# ``refine_pixels_unchecked`` as ``run_fits`` compiles it: with XLA's loop emitters it
# compiles 1.5x faster and runs as fast (core.jit).
pixel_fits_jit = top_level(
    refine_pixels_unchecked,
    LOOP_EMITTERS,
    ("setup", "intrinsics", "robust", "iters", "irls_rounds"),
)


def compile_ahead(data: PixelData, *, setup: str, jobs=((None, 8, 4),), intrinsics: bool = False,
                  robust: bool = True) -> threading.Thread:  # fmt: skip
    """Compile the pixel refinement for ``data``'s shapes in a background thread while
    the caller does other work (on a CPU a compile takes seconds; XLA releases Python's
    lock while it compiles). ``jobs``: ``(batch, iters, irls_rounds)`` per program that
    ``run_fits`` will call, batch None for one fit or B for a (B, S) batch of sample
    weights (default: ``refine_pixels``'s one fit). Returns the started thread; ``join()``
    it before the first fit (a fit started before its compile has finished compiles
    again). A failure here is ignored: the fit then compiles as usual.
    """
    data = PixelData(*data)
    S = int(np.asarray(data.sample_mask).shape[0])

    def f64(*shape):
        return jax.ShapeDtypeStruct(shape, jnp.float64)

    def work():
        try:
            with jax.enable_x64(True):
                args = [jax.ShapeDtypeStruct(np.shape(x), jnp.asarray(x).dtype) for x in data[:4]]
                for b, iters, rounds in jobs:
                    W = f64(S) if b is None else f64(int(b), S)
                    pixel_fits_jit.lower(
                        *args, W, f64(4, 4), f64(4, 4), f64(3, 3), f64(12),
                        setup=setup, intrinsics=bool(intrinsics), robust=bool(robust),
                        iters=int(iters), irls_rounds=int(rounds),
                    ).compile()  # fmt: skip
        except Exception:  # noqa: BLE001 - only an optimisation; the fit compiles itself
            pass

    thread = threading.Thread(target=work, name="compile-pixel-refinement", daemon=True)
    thread.start()
    return thread


def run_fits(
    data, W, T_fixed, T_moving, K, dist12, setup, intrinsics, robust, iters, irls_rounds
) -> PixelFit:
    """``refine_pixels_unchecked`` in float64 on checked numpy input; numpy out (the
    leading dims of ``W`` (..., S) in front)."""
    with jax.enable_x64(True):
        fits = pixel_fits_jit(
            *(jnp.asarray(x) for x in data[:4]),
            jnp.asarray(W, jnp.float64),
            jnp.asarray(T_fixed),
            jnp.asarray(T_moving),
            jnp.asarray(K),
            jnp.asarray(dist12),
            setup=setup,
            intrinsics=bool(intrinsics),
            robust=bool(robust),
            iters=int(iters),
            irls_rounds=int(irls_rounds),
        )
        return PixelFit(*(np.asarray(x) for x in fits))


def refits(data, fit, W, setup, intrinsics, robust, iters, irls_rounds) -> PixelFit:
    """The fits (numpy) of the sample-weight rows ``W`` (B, S), all started from ``fit``,
    in one batch of ``refine_pixels_unchecked``."""
    K, dist12, _ = check_camera(fit.K, fit.dist, intrinsics)
    T_fixed = check_pose("fit.T_fixed", fit.T_fixed)
    T_moving = check_pose("fit.T_moving", fit.T_moving)
    return run_fits(
        data, W, T_fixed, T_moving, K, dist12, setup, intrinsics, robust, iters, irls_rounds
    )
