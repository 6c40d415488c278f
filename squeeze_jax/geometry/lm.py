"""Levenberg-Marquardt on the pixel reprojection error, for the PnP and IPPE solvers.

The LM (``lm``) works over the local 6-vector [rotation vector, translation], with
analytic gradient, Gauss-Newton matrix and full Hessian; each iteration tries several
dampings of both Gauss-Newton and Newton steps in parallel and keeps the best, so it
converges in a few iterations even at the non-zero-residual minima of few-point and
planar problems, where plain Gauss-Newton crawls along a nearly flat valley.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.linalg import spd_solve
from squeeze_jax.geometry.points import reproject, wmean

__all__ = ["lm"]

_LM_LAMBDA0 = 1e-2
_LM_TRIALS = (1e-2, 1.0, 1e2)  # Gauss-Newton dampings tried per iteration, x lambda
_LM_NEWTON_TRIALS = (1e-3,)  # full-Hessian dampings tried per iteration, x lambda
_LM_LAMBDA_MIN = 1e-12
_LM_LAMBDA_MAX = 1e12


def _cost(K, R, t, P, uv, w):
    """Weighted sum of squared pixel residuals."""
    pred = reproject(K, R, t, P)[0]
    return jnp.sum(w * jnp.sum((pred - uv) ** 2, axis=-1))


def _lm_system(K, P, uv, w, R, t, hessian: bool = True):
    """Gradient g, Gauss-Newton matrix J^T J and second-order term sum_i r_i Hess(r_i)
    of half the weighted squared pixel error at (R, t), in the local coordinates
    [dw, dt] of R <- exp(dw) R, t <- t + dt (all analytic)."""
    A2 = K[:2, :2]
    _, zs, _, xn = reproject(K, R, t, P)
    pred = xn @ A2.T + K[:2, 2]
    rho = (pred - uv) * w[:, None]  # w_i (f_i - uv_i)
    inv_z = 1.0 / zs
    o = jnp.zeros_like(inv_z)
    Jn = jnp.stack(  # d xn / d p_C, (N, 2, 3)
        [
            jnp.stack([inv_z, o, -xn[:, 0] * inv_z], -1),
            jnp.stack([o, inv_z, -xn[:, 1] * inv_z], -1),
        ],
        axis=-2,
    )
    Jt = jnp.einsum("ij,njk->nik", A2, Jn)  # d pixel / d t (= d pixel / d p_C)
    q = P @ R.T  # R p, (N, 3)
    Q = se3.hat(q)
    J = jnp.concatenate([-Jt @ Q, Jt], axis=-1)  # (N, 2, 6); d p_C / d w = -[R p]_x
    g = jnp.sum(J * rho[:, :, None], axis=(0, 1))
    Jw = J.reshape(-1, 6) * jnp.repeat(jnp.sqrt(w), 2)[:, None]
    # J^T W J as a broadcast-and-sum: faster than a batched matmul of tiny matrices on CPU.
    H = jnp.sum(Jw[:, :, None] * Jw[:, None, :], axis=0)
    if not hessian:
        return g, H, jnp.zeros_like(H)

    # sum_ic rho_ic Hess(f_ic): the projection's curvature (S, per point, in p_C) mapped
    # through d p_C / d(w, t) = [-Q, I], plus the rotation's own curvature (w-w block).
    e = rho @ A2  # weights of Hess(x/z) and Hess(y/z)
    iz2 = inv_z * inv_z
    s02, s12 = -e[:, 0] * iz2, -e[:, 1] * iz2
    s22 = 2.0 * (e[:, 0] * xn[:, 0] + e[:, 1] * xn[:, 1]) * iz2
    S = jnp.stack(
        [jnp.stack([o, o, s02], -1), jnp.stack([o, o, s12], -1), jnp.stack([s02, s12, s22], -1)],
        axis=-2,
    )
    SQ = S @ Q
    b = jnp.einsum("nc,nck->nk", rho, Jt)  # Jt^T rho per point
    bq = b[:, :, None] * q[:, None, :]
    eye3 = jnp.eye(3, dtype=P.dtype)
    Hww = jnp.sum(
        jnp.swapaxes(Q, -1, -2) @ SQ
        + 0.5 * (bq + jnp.swapaxes(bq, -1, -2))
        - jnp.sum(b * q, -1)[:, None, None] * eye3,
        axis=0,
    )
    Hwt = -jnp.sum(jnp.swapaxes(SQ, -1, -2), axis=0)
    Htt = jnp.sum(S, axis=0)
    H2 = jnp.concatenate([jnp.concatenate([Hww, Hwt], -1), jnp.concatenate([Hwt.T, Htt], -1)], -2)
    return g, H, H2


def _lm_steps(K, P, uv, w, R, t, cost, lam, iters: int, fast: bool = False):
    """``iters`` LM iterations on (R, t) for *centred* object points P (see ``lm``).

    Local 6-vector [dw, dt]: R <- exp(dw) R, t <- t + dt. Each iteration builds, once,
    the gradient g, the Gauss-Newton matrix J^T J and the full Hessian (``_lm_system``),
    then tries in parallel the damped steps (H + lam m diag(J^T J)) d = -g for the
    Gauss-Newton H with every ``m`` in ``_LM_TRIALS`` and for the full Hessian with every
    ``m`` in ``_LM_NEWTON_TRIALS``, keeping the step with the lowest weighted squared pixel
    error if it beats the current one (and its lambda); if none does, the pose is kept
    and lambda grows. The spread of dampings avoids the wasted iterations of the classic
    one-trial schedule, and the Newton steps converge quadratically where Gauss-Newton is
    only linear: at the non-zero-residual minima of few-point and (near-)planar problems,
    whose nearly flat valleys otherwise take dozens of iterations. With ``fast`` (static)
    it is classic LM instead: one damped Gauss-Newton trial per iteration, no Hessian.
    Returns (R, t, cost, lam).
    """
    dtype = P.dtype
    m_gn = jnp.asarray((1.0,) if fast else _LM_TRIALS, dtype=dtype)
    m_nt = jnp.asarray(() if fast else _LM_NEWTON_TRIALS, dtype=dtype)

    def step(_, state):
        R, t, cost, lam = state
        g, H, H2 = _lm_system(K, P, uv, w, R, t, hessian=not fast)
        dg = jnp.diagonal(H)
        dg = dg + 1e-12 * jnp.max(dg)

        def trial(A, lam_k):
            delta = -spd_solve(A + jnp.diag(lam_k * dg), g)
            R_k = se3.exp_so3_unchecked(delta[:3]) @ R
            t_k = t + delta[3:]
            return R_k, t_k, _cost(K, R_k, t_k, P, uv, w)

        lams = lam * jnp.concatenate([m_gn, m_nt])
        As = jnp.concatenate(
            [jnp.broadcast_to(H, (m_gn.size, 6, 6)), jnp.broadcast_to(H + H2, (m_nt.size, 6, 6))]
        )
        R_k, t_k, cost_k = jax.vmap(trial)(As, lams)
        cost_k = jnp.where(jnp.isfinite(cost_k), cost_k, jnp.inf)
        k = jnp.argmin(cost_k)
        accept = cost_k[k] < cost
        R = jnp.where(accept, R_k[k], R)
        t = jnp.where(accept, t_k[k], t)
        cost = jnp.where(accept, cost_k[k], cost)
        lam = jnp.where(accept, lams[k] * (0.3 if fast else 1.0), lam * (10.0 if fast else 1e4))
        lam = jnp.clip(lam, _LM_LAMBDA_MIN, _LM_LAMBDA_MAX)
        return R, t, cost, lam

    return jax.lax.fori_loop(0, iters, step, (R, t, cost, lam))


def lm(K, P, uv, w, R, t, iters: int, fast: bool = False):
    """Refine starts R (S, 3, 3), t (S, 3) by ``iters`` Levenberg-Marquardt iterations
    each on the weighted squared pixel reprojection error. Returns the refined
    (R (S, 3, 3), t (S, 3), cost (S,)); a non-finite cost is returned as +inf.

    The object is rotated about its weighted centroid c (the state is R and the
    centroid's camera position R c + t): the same linearised step as rotating about the
    camera centre, but a retraction that does not swing the object around the camera.
    """
    c = wmean(P, w)
    Pc = P - c

    def run(R, t):
        t = t + R @ c
        cost = _cost(K, R, t, Pc, uv, w)
        if iters > 0:  # static
            lam = jnp.asarray(_LM_LAMBDA0, dtype=cost.dtype)
            R, t, cost, _ = _lm_steps(K, Pc, uv, w, R, t, cost, lam, iters, fast)
        return R, t - R @ c, jnp.where(jnp.isfinite(cost), cost, jnp.inf)

    return jax.vmap(run)(R, t)
