"""General PnP: a Hartley-conditioned DLT, POSIT and both IPPE planar poses as linear
starts, each refined by Levenberg-Marquardt, the lowest final reprojection error kept.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_real
from squeeze_jax.core.linalg import as_common_dtype, safe_div, spd_solve
from squeeze_jax.geometry.inputs import check_array, check_iters, check_n, check_weights
from squeeze_jax.geometry.ippe import planar_starts
from squeeze_jax.geometry.lm import lm
from squeeze_jax.geometry.points import (
    MIN_DEPTH,
    all_finite,
    normalize_pixels,
    park_unused,
    placeholder,
    sanitize,
    sanitize_K,
    sanitize_weights,
    spread_ok,
    wmean,
)

__all__ = ["pnp", "pnp_unchecked"]

_POSIT_ITERS = 8


# --------------------------------------------------------------------------- #
# DLT on normalised coordinates (Hartley-conditioned), weighted.
# --------------------------------------------------------------------------- #


def _dlt(P, xy, w):
    """Pose from the 3x4 projection matrix fitted linearly to x_i ~ [R | t] p_i.

    Both sides are conditioned (centred, isotropically scaled; Hartley 1997); the
    solution is the eigenvector of the smallest eigenvalue of A^T W A. Needs >= 6
    non-coplanar points; otherwise the (finite) result is garbage and another start wins.
    """
    W = jnp.sum(w)
    cP = (w @ P) / W
    sP = safe_div(jnp.sqrt(3.0), jnp.sqrt((w @ jnp.sum((P - cP) ** 2, -1)) / W))
    cx = (w @ xy) / W
    sx = safe_div(jnp.sqrt(2.0), jnp.sqrt((w @ jnp.sum((xy - cx) ** 2, -1)) / W))
    sP = jnp.where(sP > 0, sP, 1.0)
    sx = jnp.where(sx > 0, sx, 1.0)
    X = jnp.concatenate([(P - cP) * sP, jnp.ones_like(P[:, :1])], -1)  # (N, 4)
    x = (xy - cx) * sx
    z = jnp.zeros_like(X)
    r1 = jnp.concatenate([X, z, -x[:, :1] * X], -1)
    r2 = jnp.concatenate([z, X, -x[:, 1:] * X], -1)
    A = jnp.concatenate([r1, r2], 0)
    ww = jnp.concatenate([w, w])
    _, V = jnp.linalg.eigh((A * ww[:, None]).T @ A)
    Pn = V[:, 0].reshape(3, 4)
    # Undo the conditioning: x = Ti^-1 Pn To X with To = [sP I, -sP cP], Ti = [sx I, -sx cx].
    Ti_inv = jnp.eye(3, dtype=P.dtype).at[:2, :2].multiply(1.0 / sx).at[:2, 2].set(cx)
    M = Ti_inv @ Pn
    Mr = M[:, :3] * sP
    mt = M[:, 3] - Mr @ cP
    d = se3.det3(Mr)
    sign = jnp.where(d < 0, -1.0, 1.0)
    scale = jnp.cbrt(jnp.abs(d))
    R = se3.project_to_so3_unchecked(sign * Mr)
    return R, safe_div(sign * mt, scale)


# --------------------------------------------------------------------------- #
# POSIT (DeMenthon & Davis 1995), weighted, centroid as reference point.
# --------------------------------------------------------------------------- #


def _posit(P, xy, w, iters: int = _POSIT_ITERS):
    """POSIT pose (R, t): scaled-orthographic fits iterated towards perspective.

    With s = 1 / t_z and eps_i = r3 . (p_i - c) / t_z, perspective is exactly
    ``x_i (1 + eps_i) = s r1 . (p_i - c) + s t_x`` (same for y), linear in (s r1, s t_x).
    Needs >= 4 non-coplanar points; robust for few points (N = 4, 5), where the DLT is
    underdetermined, and converges when the object is small against its distance.
    Coplanar sets give garbage (finite) and are left to the IPPE starts.
    """
    c = wmean(P, w)
    A = jnp.concatenate([P - c, jnp.ones_like(P[:, :1])], axis=-1)  # (N, 4)
    AtA = (A * w[:, None]).T @ A
    AtA = AtA + 10.0 * se3.eps(A) * jnp.max(jnp.diagonal(AtA)) * jnp.eye(4, dtype=A.dtype)
    pinv = spd_solve(AtA, (A * w[:, None]).T)  # (4, N), fixed over the iterations

    def fit(eps):
        IJ = (pinv @ (xy * (1.0 + eps)[:, None])).T  # rows (s r1, s t_x), (s r2, s t_y)
        I, J = IJ[0, :3], IJ[1, :3]
        nI, nJ = jnp.linalg.norm(I), jnp.linalg.norm(J)
        s = jnp.sqrt(nI * nJ)
        r1, r2 = safe_div(I, nI), safe_div(J, nJ)
        e = 0.5 * jnp.dot(r1, r2)  # symmetric orthogonalisation of (r1, r2)
        r1, r2 = r1 - e * r2, r2 - e * r1
        r1 = safe_div(r1, jnp.linalg.norm(r1))
        r2 = safe_div(r2, jnp.linalg.norm(r2))
        R = jnp.stack([r1, r2, jnp.cross(r1, r2)])
        tz = safe_div(1.0, s)
        t = jnp.stack([IJ[0, 3] * tz, IJ[1, 3] * tz, tz])
        return R, t

    def step(_, eps):
        R, t = fit(eps)
        return safe_div((P - c) @ R[2], t[2])

    R, t = fit(jax.lax.fori_loop(0, iters, step, jnp.zeros_like(P[:, 0])))
    R = se3.project_to_so3_unchecked(R)  # the orthogonalisation above is only first-order
    return R, t - R @ c


# --------------------------------------------------------------------------- #
# The solver.
# --------------------------------------------------------------------------- #


def _pnp_single(K, P, uv, w, max_rms, *, iters, fast=False):
    dtype = P.dtype
    finite = all_finite(P, uv, w) & jnp.all(w >= 0)
    K, K_ok = sanitize_K(K)
    P, uv = sanitize(P), sanitize(uv)
    w, ws = sanitize_weights(w)
    P, uv = park_unused(P, ws), park_unused(uv, ws)
    enough = jnp.sum(w > 0) >= 4
    xy = normalize_pixels(K, uv)
    spread = spread_ok(P, ws) & spread_ok(xy, ws)

    Rd, td = _dlt(P, xy, ws)
    Rp, tp = _posit(P, xy, ws)
    if fast:  # static: the non-planar starts only (DLT, POSIT), classic LM
        R0, t0 = jnp.stack([Rd, Rp]), jnp.stack([td, tp])
    else:
        Rh, th = planar_starts(P, xy, ws)
        R0 = jnp.concatenate([jnp.stack([Rd, Rp]), Rh])
        t0 = jnp.concatenate([jnp.stack([td, tp]), th])
    Rs, ts, costs = lm(K, P, uv, ws, R0, t0, iters, fast)
    k = jnp.argmin(costs)
    R, t, cost = Rs[k], ts[k], costs[k]

    rms = jnp.sqrt(cost / jnp.sum(ws))
    z = (P @ R.T + t)[:, 2]
    in_front = jnp.all((z > MIN_DEPTH) | (w == 0))
    T = se3.make_unchecked(R, t)
    valid = finite & K_ok & enough & spread & in_front & (rms <= max_rms) & all_finite(T)
    return jnp.where(valid, T, placeholder(dtype)), valid


@functools.partial(jax.jit, static_argnames=("iters", "fast"))
def pnp_unchecked(K, points_X, uv, weights, max_rms_px=2.0, *, iters: int = 15, fast: bool = False):
    """Batched PnP without input checks. Returns (T_C_X (..., 4, 4), valid (...))."""
    f = functools.partial(_pnp_single, iters=iters, fast=fast)
    max_rms_px = jnp.asarray(max_rms_px, dtype=points_X.dtype)
    return jnp.vectorize(f, signature="(3,3),(n,3),(n,2),(n),()->(4,4),()")(
        K, points_X, uv, weights, max_rms_px
    )


def pnp(
    K,
    points_X,
    uv,
    weights=None,
    *,
    iters: int = 15,
    max_rms_px: float = 2.0,
    fast: bool = False,
):
    """Camera pose from 3D-2D correspondences (general PnP). Returns ``(T_C_X, valid)``.

    ``K`` (..., 3, 3) intrinsics, ``points_X`` (..., N, 3) object points in frame X,
    ``uv`` (..., N, 2) their pixels, ``weights`` (..., N) optional per-point weights
    (0 ignores a point; default all ones); batch dims broadcast. Returns ``T_C_X``
    (..., 4, 4), the pose of X in the camera, and ``valid`` (...,).

    Method: four linear starts, a Hartley-conditioned DLT of the projection matrix
    (>= 6 non-coplanar points), POSIT (DeMenthon & Davis 1995; >= 4 non-coplanar points)
    and both IPPE poses (Collins & Bartoli 2014) of the points' best-fit plane from its
    conditioned DLT homography (planar and near-planar sets, both branches of the planar
    ambiguity), are each refined by ``iters`` Levenberg-Marquardt iterations on the
    weighted squared pixel reprojection error ``sum_i w_i ||pi(K, T p_i) - uv_i||^2``
    (analytic derivatives, local ``[rotvec, t]`` update, Gauss-Newton and Newton steps)
    and the lowest error is kept. With unit weights this is the objective of OpenCV's
    ``SOLVEPNP_ITERATIVE``. Compiled cost is fixed: 4 starts x ``iters`` iterations.
    ``fast=True`` keeps only the non-planar starts (DLT and POSIT) and refines them by
    classic one-trial LM: for well-spread non-coplanar sets of >= 6 points (e.g. a box's
    corners), several times cheaper.

    ``valid`` is False for non-finite inputs, negative weights, a singular ``K``, fewer
    than 4 points with weight > 0, collinear object or image points, any weighted point
    at or behind the camera in the solution, or a weighted reprojection RMS
    ``sqrt(sum w ||e||^2 / sum w)`` above ``max_rms_px`` pixels (no convergence). Then
    ``T_C_X`` is the placeholder (identity rotation, ``t = (0, 0, 1)``); never NaN.
    Concrete non-finite input or negative weights raise ``ValueError``.
    """
    iters = check_iters(iters)
    max_rms_px = check_real("max_rms_px", max_rms_px, positive=True, finite=False)
    K = check_array("K", K, (3, 3))
    points_X = check_array("points_X", points_X, (None, 3))
    uv = check_array("uv", uv, (None, 2))
    n = points_X.shape[-2]
    check_n("uv", uv, n, -2)
    weights = check_weights(weights, n, points_X.dtype)
    K, points_X, uv, weights = as_common_dtype(K, points_X, uv, weights)
    return pnp_unchecked(K, points_X, uv, weights, max_rms_px, iters=iters, fast=bool(fast))
