"""The pixel refinement's solver: robust, equilibrated Levenberg-Marquardt, jitted and
batched (``refine_pixels_unchecked``).

Each linear system is solved after Jacobi equilibration (every parameter scaled to a unit
diagonal of the normal matrix), so pixels, metres and distortion coefficients mix without
losing precision, and ``cond`` is the condition number of that equilibrated matrix.

Solver: Levenberg-Marquardt (damped Gauss-Newton, Marquardt 1963, on the equilibrated
normal equations; the damping schedule of ``squeeze_jax.geometry.lm``, whose solver is
specialised to one 6-dof pose) with the Jacobian by the chain rule (``model.
predict_with_jacobian``; the batched fits ran ~2x slower with autodiff).
Each loop step evaluates one state (residuals and Jacobian together) and keeps it if it
lowers the cost, so the compiled loop holds the model once. The LM runs inside
``irls_rounds`` rounds of iteratively re-weighted least squares (the damping restarts in
each) for a Huber loss (Huber 1964) on each corner's 2-D
residual norm ``e``: weight ``min(1, c / e)`` with ``c = 1.345 s`` and the robust scale
``s = 1.4826 median(e)`` over the used corners, re-estimated at the start of every round
(and once more at the solution). For Gaussian corner noise of ``sigma`` px per
coordinate, ``median(e) = 1.177 sigma``, so ``s = 1.745 sigma``, ``c = 2.35 sigma`` and
about 6 % of the inlier corners are (mildly) down-weighted. Beyond ``REJECT_K c`` (7
sigma; an inlier gets there with probability 2e-11) a corner's weight is 0 (the
"skipped" Huber estimator, Hampel et al., "Robust Statistics", 1986, sec. 2.5): a Huber
weight bounds each corner's influence but does not remove it, and a whole mis-detected
board pulls with all its corners in one direction (12 px on 35 corners moved the camera
by 6 sd under plain Huber). At the solution, the noise level and the Gauss-Newton
covariance (see ``uncertainty``).

``refine_pixels_unchecked`` is jitted, float64 if its inputs are, and broadcasts over
leading batch dims of every input: a (B, S) batch of sample weights runs B fits
(bootstrap resamples, leave-one-out) in one program, a batch of problems as many
independent fits. It never raises and never returns NaN; ``valid`` is False (identity
poses, zero covariance, +inf errors) where the input is bad, a used corner is behind the
camera at the solution, there are no more corner coordinates than unknowns or the
equilibrated normal matrix is singular or ill-conditioned (``cond >= COND_LIMIT``: a
degenerate motion set).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from squeeze_jax.calibration.pixels.model import (
    COND_LIMIT,
    HUBER_CONSISTENCY,
    HUBER_K,
    MAD_K,
    MIN_DEPTH,
    REJECT_K,
    K_of,
    chain,
    check_setup,
    make_state,
    n_params,
    predict_with_jacobian,
    retract,
)
from squeeze_jax.calibration.pixels.results import PixelFit
from squeeze_jax.core import se3
from squeeze_jax.core.checks import transform_p

__all__ = ["fit_one", "refine_pixels_unchecked"]

_LAMBDA0 = 1e-3
_SCALE_FLOOR_PX = 1e-12


def _select(pred, a, b):
    """``a`` where ``pred`` else ``b``, leaf by leaf (pytrees of the same structure)."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _weighted_median(x, w):
    """The weighted median of x (M,) with weights w (M,) >= 0 (0 if all weights are 0)."""
    key = jnp.where(w > 0, x, jnp.inf)
    order = jnp.argsort(key)
    xs, cw = key[order], jnp.cumsum(w[order])
    i = jnp.argmax(cw >= 0.5 * cw[-1])
    return jnp.where(cw[-1] > 0, xs[i], 0.0)


def _robust_weights(e, corner_w, robust):
    """Skipped-Huber weights (S, N) of residual norms ``e`` and the robust scale s (px):
    1 up to c = 1.345 s, c / e up to ``REJECT_K`` c, 0 beyond."""
    s = MAD_K * _weighted_median(e.reshape(-1), corner_w.reshape(-1))
    if not robust:
        return jnp.ones_like(e), s
    c = HUBER_K * jnp.maximum(s, _SCALE_FLOOR_PX)
    hub = jnp.where(e <= c, 1.0, c / jnp.where(e <= c, 1.0, e))
    return jnp.where(e <= REJECT_K * c, hub, 0.0), s


def _equilibrate(H):
    """Jacobi scaling d = sqrt(diag H) (floored) and the scaled matrix H / (d d^T)."""
    dg = jnp.diagonal(H)
    dmax = jnp.max(dg)
    d = jnp.sqrt(jnp.where(dg > 1e-300 + 1e-20 * dmax, dg, jnp.maximum(dmax, 1.0)))
    return d, H / (d[:, None] * d[None, :])


def fit_one(
    op, ip, cm, T_R_E, w, T_fixed, T_moving, K, dist12, *, setup, intrinsics, robust, iters, rounds
):
    """One problem: see ``refine_pixels_unchecked``. Returns the ``PixelFit`` fields."""
    dt = op.dtype
    P = n_params(intrinsics)
    S = op.shape[0]
    eye4 = jnp.eye(4, dtype=dt)

    # Sanitise: a non-finite corner or pose would poison the sums even with weight 0.
    used_s = w > 0
    fin_c = jnp.all(jnp.isfinite(op), -1) & jnp.all(jnp.isfinite(ip), -1)
    fin_e = jnp.all(jnp.isfinite(T_R_E), (-1, -2))
    rigid = transform_p(jnp.where(fin_e[:, None, None], T_R_E, eye4))
    ok_in = (
        jnp.all(jnp.where(used_s[:, None] & cm, fin_c, True))
        & jnp.all(jnp.where(used_s, rigid & fin_e, True))
        & jnp.all(jnp.isfinite(w))
        & jnp.all(w >= 0)
        & transform_p(T_fixed)
        & transform_p(T_moving)
        & jnp.all(jnp.isfinite(K))
        & jnp.all(jnp.isfinite(dist12))
        & (K[0, 0] > 0)
        & (K[1, 1] > 0)
    )
    op = jnp.where(fin_c[..., None], op, 0.0)
    ip = jnp.where(fin_c[..., None], ip, 0.0)
    T_R_E = jnp.where((fin_e & rigid)[:, None, None], T_R_E, eye4)
    w = jnp.where(jnp.isfinite(w) & (w > 0), w, 0.0).astype(dt)
    cm = cm & fin_c
    state0 = make_state(
        jnp.where(jnp.isfinite(T_fixed), T_fixed, eye4),
        jnp.where(jnp.isfinite(T_moving), T_moving, eye4),
        jnp.where(jnp.isfinite(K), K, jnp.eye(3, dtype=dt)),
        jnp.where(jnp.isfinite(dist12), dist12, 0.0),
    )
    corner_w = w[:, None] * cm  # (S, N), multiplicities
    used_c = corner_w > 0

    def front_of(z):
        return jnp.all(jnp.where(used_c, z > MIN_DEPTH, True))

    def linearise(state, omega):
        """At ``state``: residuals r (S, N, 2), every used corner in front, the weighted
        cost (inf if not in front), J^T W J (P, P) and J^T W r (P,)."""
        uv, z, J = predict_with_jacobian(state, T_R_E, op, setup, intrinsics)
        r = jnp.where(cm[..., None], uv - ip, 0.0)
        Jw = jnp.where(cm[..., None, None], J, 0.0) * omega[..., None, None]
        J = J.reshape(-1, P)
        Jw = Jw.reshape(-1, P)
        front = front_of(z)
        c = jnp.sum(omega * jnp.sum(r * r, -1))
        c = jnp.where(front & jnp.isfinite(c), c, jnp.inf)
        return r, front, c, Jw.T @ J, Jw.T @ r.reshape(-1)

    def step(i, carry):
        """One evaluation: every ``iters + 1``-th step re-weights (Huber weights and the
        robust scale from the best state's residuals) and re-evaluates the best state
        under them; the others evaluate the last LM proposal and keep it if it lowers the
        cost. Then the next proposal: the damped, equilibrated Gauss-Newton step from the
        best state."""
        best, best_lin, cand, lam, omega, hub, s = carry
        reweight = i % (iters + 1) == 0
        hub_n, s_n = _robust_weights(jnp.sqrt(jnp.sum(best_lin[0] ** 2, -1)), corner_w, robust)
        omega = jnp.where(reweight, corner_w * hub_n, omega)
        hub, s = jnp.where(reweight, hub_n, hub), jnp.where(reweight, s_n, s)
        cand = _select(reweight, best, cand)
        best_cost = jnp.where(reweight, jnp.inf, best_lin[2])
        lam = jnp.where(reweight, jnp.asarray(_LAMBDA0, dt), lam)
        lin = linearise(cand, omega)
        accept = lin[2] < best_cost
        best = _select(accept, cand, best)
        best_lin = _select(accept, lin, best_lin)
        lam = jnp.clip(jnp.where(accept, lam * 0.3, lam * 10.0), 1e-12, 1e12)
        d, Hs = _equilibrate(best_lin[3])
        # One LU solve per step, one after the loop: never two LAPACK calls at once (see
        # core.linalg.after); LAPACK compiles ~2x faster than an unrolled Cholesky.
        delta = -jnp.linalg.solve(Hs + lam * jnp.eye(P, dtype=dt), best_lin[4] / d) / d
        delta = jnp.where(jnp.all(jnp.isfinite(delta)), delta, 0.0)
        return best, best_lin, retract(delta, best, intrinsics), lam, omega, hub, s

    lin0 = linearise(state0, corner_w)[:2] + (
        jnp.asarray(jnp.inf, dt),
        jnp.zeros((P, P), dt),
        jnp.zeros(P, dt),
    )
    carry = (
        state0,
        lin0,
        state0,
        jnp.asarray(_LAMBDA0, dt),
        corner_w,
        jnp.ones_like(corner_w),
        jnp.zeros((), dt),
    )
    # rounds x (1 re-weighting + iters LM steps), and a last re-weighting at the solution.
    n_steps = rounds * (iters + 1) + 1
    state, (r, front, _, H, _), _, _, omega, hub, s = jax.lax.fori_loop(0, n_steps, step, carry)
    e2 = jnp.sum(r * r, -1)
    tf, Rf, tm, Rm, kin, dist = state
    T_C_M = chain(se3.make_unchecked(Rf, tf), se3.make_unchecked(Rm, tm), T_R_E, setup)

    # At the solution: noise level and covariance.
    n_coords = 2.0 * jnp.sum(corner_w)
    dof = n_coords - P
    sigma2 = jnp.sum(omega * e2) / jnp.maximum(dof, 1.0)
    if robust:  # static: the Huber weights shrink the sum (``model.huber_consistency``)
        sigma2 = sigma2 / HUBER_CONSISTENCY
    d, Hs = _equilibrate(H)
    Hs_inv = jnp.linalg.solve(Hs, jnp.eye(P, dtype=dt))
    cond = jnp.sqrt(jnp.sum(Hs * Hs) * jnp.sum(Hs_inv * Hs_inv))
    cond = jnp.where(jnp.isfinite(cond), cond, jnp.inf)
    cov = sigma2 * Hs_inv / (d[:, None] * d[None, :])
    cov = 0.5 * (cov + cov.T)
    rms = jnp.sqrt(jnp.sum(corner_w * e2) / jnp.maximum(jnp.sum(corner_w), 1e-300))
    n_c = jnp.sum(cm, -1)
    rms_s = jnp.sqrt(jnp.sum(jnp.where(cm, e2, 0.0), -1) / jnp.maximum(n_c, 1))

    T_f, T_m = se3.make_unchecked(Rf, tf), se3.make_unchecked(Rm, tm)
    finite = (
        jnp.all(jnp.isfinite(T_f))
        & jnp.all(jnp.isfinite(T_m))
        & jnp.all(jnp.isfinite(kin))
        & jnp.all(jnp.isfinite(dist))
        & jnp.all(jnp.isfinite(cov))
        & jnp.isfinite(sigma2)
        & jnp.all(jnp.isfinite(e2))
    )
    valid = ok_in & finite & front & (dof > 0) & (cond < COND_LIMIT) & jnp.all(jnp.diag(cov) >= 0)

    def pick(x, placeholder):
        return jnp.where(valid, x, placeholder)

    cov = pick(cov, 0.0)
    inf = jnp.asarray(jnp.inf, dt)
    return (
        pick(T_f, eye4),
        pick(T_m, eye4),
        pick(K_of(kin), K_of(state0[4])),
        pick(dist, state0[5]),
        pick(jnp.sqrt(sigma2), inf),
        pick(rms, inf),
        pick(rms_s, inf),
        cov,
        cov[:6, :6],
        jnp.sqrt(jnp.diag(cov)[:6]),
        valid,
        n_coords,
        jnp.asarray(P, dt),
        cond,
        pick(s, inf),
        pick(r, 0.0),
        pick(jnp.where(used_c, hub, 0.0), 0.0),
        pick(T_C_M, jnp.broadcast_to(eye4, (S, 4, 4))),
    )


_SIGNATURE = (
    "(s,n,i),(s,n,j),(s,n),(s,a,a),(s),(a,a),(a,a),(b,b),(d)"
    "->(a,a),(a,a),(b,b),(d),(),(),(s),(p,p),(c,c),(c),(),(),(),(),(),(s,n,j),(s,n),(s,a,a)"
)


@functools.partial(
    jax.jit, static_argnames=("setup", "intrinsics", "robust", "iters", "irls_rounds")
)
def refine_pixels_unchecked(
    object_points,
    image_points,
    corner_mask,
    T_R_E,
    sample_weights,
    T_fixed,
    T_moving,
    K,
    dist12,
    *,
    setup: str,
    intrinsics: bool = False,
    robust: bool = True,
    iters: int = 8,
    irls_rounds: int = 4,
) -> PixelFit:
    """The pixel refinement, jitted and unchecked: a ``PixelFit`` (see the module doc).

    ``object_points`` (..., S, N, 3) m, ``image_points`` (..., S, N, 2) px, ``corner_mask``
    (..., S, N) bool, ``T_R_E`` (..., S, 4, 4), ``sample_weights`` (..., S) >= 0, the
    starts ``T_fixed``, ``T_moving`` (..., 4, 4), ``K`` (..., 3, 3) and ``dist12``
    (..., 12) (``camera_model.pad_dist``); leading dims broadcast (a (B, S) batch of
    weights: B fits of one recording). Static: ``setup`` (``SETUPS``), ``intrinsics``,
    ``robust`` (False: plain least squares), ``iters`` LM iterations per IRLS round and
    ``irls_rounds``. Every output has the broadcast batch shape in front.
    """
    check_setup(setup)
    f = functools.partial(
        fit_one,
        setup=setup,
        intrinsics=bool(intrinsics),
        robust=bool(robust),
        iters=int(iters),
        rounds=int(irls_rounds),
    )
    out = jnp.vectorize(f, signature=_SIGNATURE)(
        object_points,
        image_points,
        jnp.asarray(corner_mask, bool),
        T_R_E,
        sample_weights,
        T_fixed,
        T_moving,
        K,
        dist12,
    )
    return PixelFit(*out)
