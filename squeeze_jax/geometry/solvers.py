"""Pose solvers in JAX: general PnP, planar-square PnP (IPPE) and rigid registration.

Conventions follow the rest of the library: ``T_a_b`` is the 4x4 pose of frame ``b`` in
frame ``a``; points are batched ``(..., N, 3)``; the camera is an OpenCV pinhole with
intrinsics ``K`` (3, 3) (or batched (..., 3, 3)), no distortion, pixels ``(u, v)``.
Every solver is pure, broadcasts over leading batch dimensions, works under ``jax.jit`` /
``jax.vmap`` and keeps the input dtype (float32 by default, float64 under
``jax.enable_x64``).

Solvers never return NaN. Each returns a boolean ``valid`` flag (shape = batch shape);
where it is False the pose is a finite placeholder (identity rotation, ``t = (0, 0, 1)``)
and must not be used.

Each public function checks shapes (always) and values (on concrete input) at the Python
boundary, raising ``ValueError`` naming the argument, then calls an unchecked jitted twin
(``pnp_unchecked``, ``_pnp_square``, ``register_unchecked``) that does no checks and is
meant for other library modules' jitted code. The private twins take a fixed ``iters`` (static) so
compiled code has a fixed cost.

Methods
-------
* ``pnp``: four linear starts, each refined by Levenberg-Marquardt (LM) on the pixel
  reprojection error, the lowest final error kept: a Hartley-conditioned DLT (>= 6
  non-coplanar points), POSIT (DeMenthon & Davis, "Model-Based Object Pose in 25 Lines
  of Code", IJCV 1995; >= 4 non-coplanar points, robust for N = 4, 5), and both IPPE
  poses (Collins & Bartoli, "Infinitesimal Plane-Based Pose Estimation", IJCV 2014) of
  the points' best-fit plane, which cover planar and near-planar sets and their two-fold
  ambiguity. (EPnP, Lepetit et al. 2009, was tried as a fifth start: next to POSIT it
  changed the result only in < 0.5% of close-range 4-5 point cases, at ~4x the compiled
  size of the DLT, so it was left out.)
* ``pnp_square``: IPPE for a square marker with OpenCV's ``SOLVEPNP_IPPE_SQUARE`` corner
  order (exact square-to-quad homography), both solutions refined by LM.
* ``register``: weighted rigid registration (Kabsch 1976; Umeyama 1991 without scale),
  determinant-corrected SVD.

The LM (``_lm``) works over the local 6-vector [rotation vector, translation], with
analytic gradient, Gauss-Newton matrix and full Hessian; each iteration tries several
dampings of both Gauss-Newton and Newton steps in parallel and keeps the best, so it
converges in a few iterations even at the non-zero-residual minima of few-point and
planar problems, where plain Gauss-Newton crawls along a nearly flat valley.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_finite, check_int, check_real, check_shape, concrete_numpy

__all__ = ["pnp", "pnp_square", "register"]

_MIN_DEPTH = 1e-6  # metres; same clamp as ``camera._project``
# Point sets whose second singular value (of the centred, weighted coordinates) is below
# this fraction of the first are treated as collinear (or coincident).
_COLLINEAR_TOL = 1e-3
# ``pnp_square``: 16 * area / perimeter^2 of the image quad (1 for a square seen
# face-on, ~4 cos(view angle) for a tilted one); below this the marker is edge-on
# (tilted more than ~89.7 degrees from the viewing direction).
_MIN_SQUARENESS = 2e-2
# ``pnp_square``: sin of each corner's turning angle must exceed this for the quad to be
# strictly convex (rules out collinear corners and degenerate quads).
_MIN_CORNER_SIN = 1e-6

_LM_LAMBDA0 = 1e-2
_LM_TRIALS = (1e-2, 1.0, 1e2)  # Gauss-Newton dampings tried per iteration, x lambda
_LM_NEWTON_TRIALS = (1e-3,)  # full-Hessian dampings tried per iteration, x lambda
_LM_LAMBDA_MIN = 1e-12
_LM_LAMBDA_MAX = 1e12
_POSIT_ITERS = 8


# --------------------------------------------------------------------------- #
# Small helpers (single problem, no batch dims).
# --------------------------------------------------------------------------- #


def _safe_div(a, b):
    """a / b with 0 where b == 0 (no inf/NaN)."""
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def _placeholder(dtype):
    return se3.make_unchecked(jnp.eye(3, dtype=dtype), jnp.array([0.0, 0.0, 1.0], dtype=dtype))


def _all_finite(*xs):
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(x)) for x in xs])


def _sanitize(x, fill=0.0):
    return jnp.where(jnp.isfinite(x), x, fill)


def _sanitize_K(K):
    """(K, ok): K if finite with an invertible focal block, else the identity."""
    ok = _all_finite(K) & (jnp.abs(K[0, 0] * K[1, 1] - K[0, 1] * K[1, 0]) > 0)
    return jnp.where(ok, K, jnp.eye(3, dtype=K.dtype)), ok


def _normalize_pixels(K, uv):
    """Pixels (N, 2) -> normalised image coordinates K2^-1 (uv - c) (N, 2)."""
    a, b, c, d = K[0, 0], K[0, 1], K[1, 0], K[1, 1]
    du = uv[:, 0] - K[0, 2]
    dv = uv[:, 1] - K[1, 2]
    det = a * d - b * c
    return jnp.stack([(d * du - b * dv) / det, (a * dv - c * du) / det], axis=-1)


def _weights(w):
    """Sanitised weights and a safe version (all ones when every weight is zero)."""
    w = jnp.where(jnp.isfinite(w) & (w > 0), w, 0.0)
    ws = jnp.where(jnp.sum(w) > 0, w, jnp.ones_like(w))
    return w, ws


def _wmean(x, w):
    return (w @ x) / jnp.sum(w)


def _park_unused(x, w):
    """Move zero-weight points onto the weighted centroid so that arbitrary (finite)
    values there cannot overflow the projection (0 * inf = NaN)."""
    return jnp.where((w > 0)[:, None], x, _wmean(x, w))


def _spread_ok(x, w):
    """False if the weighted points x (N, d) are collinear or coincident."""
    y = jnp.sqrt(w)[:, None] * (x - _wmean(x, w))
    n, d = y.shape
    if n < d:  # static: pad so there are at least two singular values
        y = jnp.concatenate([y, jnp.zeros((d - n, d), y.dtype)], axis=0)
    s = jnp.linalg.svd(y, compute_uv=False)
    return (s[0] > 0) & (s[1] > _COLLINEAR_TOL * s[0])


def _kabsch(P, Q, w):
    """R, t minimising sum_i w_i ||R p_i + t - q_i||^2 (det-corrected SVD)."""
    pm, qm = _wmean(P, w), _wmean(Q, w)
    H = ((P - pm) * w[:, None]).T @ (Q - qm)  # sum w p q^T
    U, _, Vt = jnp.linalg.svd(H)
    d = jnp.sign(se3.det3(Vt.T @ U.T))
    d = jnp.where(d == 0, 1.0, d)
    D = jnp.diag(jnp.stack([jnp.ones_like(d), jnp.ones_like(d), d]))
    R = Vt.T @ D @ U.T
    return R, qm - R @ pm


def reproject(K, R, t, P):
    """Pixels (N, 2), clamped depths (N,), raw depths (N,), normalised xy (N, 2)."""
    pc = P @ R.T + t
    z = pc[:, 2]
    zs = jnp.where(z > _MIN_DEPTH, z, _MIN_DEPTH)
    xn = pc[:, :2] / zs[:, None]
    return xn @ K[:2, :2].T + K[:2, 2], zs, z, xn


def _cost(K, R, t, P, uv, w):
    """Weighted sum of squared pixel residuals."""
    pred = reproject(K, R, t, P)[0]
    return jnp.sum(w * jnp.sum((pred - uv) ** 2, axis=-1))


def _solve3(M, b):
    """Solve the 3x3 system M x = b by the adjugate (Cramer); 0 if M is singular."""
    c0 = jnp.cross(M[1], M[2])
    c1 = jnp.cross(M[2], M[0])
    c2 = jnp.cross(M[0], M[1])
    det = jnp.dot(M[0], c0)
    adj = jnp.stack([c0, c1, c2], axis=-1)  # M^-1 = adj / det
    return _safe_div(adj @ b, det)


def _translation_ls(R, P, xy, w):
    """Translation minimising the algebraic error sum w ||[I | -x_i] (R p_i + t)||^2.

    Linear given R (as in IPPE's ``computeTranslation``); xy are normalised coordinates.
    """
    q = P @ R.T
    x, y = xy[:, 0], xy[:, 1]
    W, Sx, Sy = jnp.sum(w), w @ x, w @ y
    Sxx = w @ (x * x + y * y)
    zero = jnp.zeros_like(W)
    M = jnp.stack(
        [jnp.stack([W, zero, -Sx]), jnp.stack([zero, W, -Sy]), jnp.stack([-Sx, -Sy, Sxx])]
    )
    b1 = x * q[:, 2] - q[:, 0]
    b2 = y * q[:, 2] - q[:, 1]
    rhs = jnp.stack([w @ b1, w @ b2, -(w @ (x * b1 + y * b2))])
    return _solve3(M, rhs)


# --------------------------------------------------------------------------- #
# Levenberg-Marquardt on the pixel reprojection error.
# --------------------------------------------------------------------------- #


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
    """``iters`` LM iterations on (R, t) for *centred* object points P (see ``_lm``).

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
            delta = -_spd_solve(A + jnp.diag(lam_k * dg), g)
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


def _lm(K, P, uv, w, R, t, iters: int, fast: bool = False):
    """Refine starts R (S, 3, 3), t (S, 3) by ``iters`` Levenberg-Marquardt iterations
    each on the weighted squared pixel reprojection error. Returns the refined
    (R (S, 3, 3), t (S, 3), cost (S,)); a non-finite cost is returned as +inf.

    The object is rotated about its weighted centroid c (the state is R and the
    centroid's camera position R c + t): the same linearised step as rotating about the
    camera centre, but a retraction that does not swing the object around the camera.
    """
    c = _wmean(P, w)
    Pc = P - c

    def run(R, t):
        t = t + R @ c
        cost = _cost(K, R, t, Pc, uv, w)
        if iters > 0:  # static
            lam = jnp.asarray(_LM_LAMBDA0, dtype=cost.dtype)
            R, t, cost, _ = _lm_steps(K, Pc, uv, w, R, t, cost, lam, iters, fast)
        return R, t - R @ c, jnp.where(jnp.isfinite(cost), cost, jnp.inf)

    return jax.vmap(run)(R, t)


# --------------------------------------------------------------------------- #
# Small linear algebra.
# --------------------------------------------------------------------------- #


def _spd_solve(A, b):
    """Solve A x = b for a small symmetric positive (semi-)definite A (n, n), b (n,) or
    (n, k), by an unrolled Cholesky factorisation. Elementwise jnp ops only, so under
    ``vmap`` it is ~20x faster on CPU than a batched LAPACK call; a non-positive pivot is
    clamped to a tiny value (finite result, rejected downstream) instead of NaN."""
    n = A.shape[-1]
    tiny = jnp.finfo(A.dtype).tiny
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(jnp.maximum(A[j, j] - sum(L[j][k] * L[j][k] for k in range(j)), tiny))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / d
    y = []
    for i in range(n):
        y.append((b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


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
    sP = _safe_div(jnp.sqrt(3.0), jnp.sqrt((w @ jnp.sum((P - cP) ** 2, -1)) / W))
    cx = (w @ xy) / W
    sx = _safe_div(jnp.sqrt(2.0), jnp.sqrt((w @ jnp.sum((xy - cx) ** 2, -1)) / W))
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
    return R, _safe_div(sign * mt, scale)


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
    c = _wmean(P, w)
    A = jnp.concatenate([P - c, jnp.ones_like(P[:, :1])], axis=-1)  # (N, 4)
    AtA = (A * w[:, None]).T @ A
    AtA = AtA + 10.0 * se3.eps(A) * jnp.max(jnp.diagonal(AtA)) * jnp.eye(4, dtype=A.dtype)
    pinv = _spd_solve(AtA, (A * w[:, None]).T)  # (4, N), fixed over the iterations

    def fit(eps):
        IJ = (pinv @ (xy * (1.0 + eps)[:, None])).T  # rows (s r1, s t_x), (s r2, s t_y)
        I, J = IJ[0, :3], IJ[1, :3]
        nI, nJ = jnp.linalg.norm(I), jnp.linalg.norm(J)
        s = jnp.sqrt(nI * nJ)
        r1, r2 = _safe_div(I, nI), _safe_div(J, nJ)
        e = 0.5 * jnp.dot(r1, r2)  # symmetric orthogonalisation of (r1, r2)
        r1, r2 = r1 - e * r2, r2 - e * r1
        r1 = _safe_div(r1, jnp.linalg.norm(r1))
        r2 = _safe_div(r2, jnp.linalg.norm(r2))
        R = jnp.stack([r1, r2, jnp.cross(r1, r2)])
        tz = _safe_div(1.0, s)
        t = jnp.stack([IJ[0, 3] * tz, IJ[1, 3] * tz, tz])
        return R, t

    def step(_, eps):
        R, t = fit(eps)
        return _safe_div((P - c) @ R[2], t[2])

    R, t = fit(jax.lax.fori_loop(0, iters, step, jnp.zeros_like(P[:, 0])))
    R = se3.project_to_so3_unchecked(R)  # the orthogonalisation above is only first-order
    return R, t - R @ c


# --------------------------------------------------------------------------- #
# Homographies and IPPE (Collins & Bartoli 2014).
# --------------------------------------------------------------------------- #


def _homography_dlt(X, x, w):
    """Weighted normalised DLT homography mapping plane points X (N, 2) to x (N, 2)."""
    W = jnp.sum(w)

    def normaliser(p):
        m = (w @ p) / W
        rms = jnp.sqrt((w @ jnp.sum((p - m) ** 2, -1)) / W)
        s = _safe_div(jnp.sqrt(2.0), rms)
        s = jnp.where(s > 0, s, 1.0)
        return m, s

    mX, sX = normaliser(X)
    mx, sx = normaliser(x)
    Xn = (X - mX) * sX
    xn = (x - mx) * sx
    one = jnp.ones_like(Xn[:, 0])
    zero = jnp.zeros_like(one)
    X0, X1, u, v = Xn[:, 0], Xn[:, 1], xn[:, 0], xn[:, 1]
    row1 = jnp.stack([X0, X1, one, zero, zero, zero, -u * X0, -u * X1, -u], -1)
    row2 = jnp.stack([zero, zero, zero, X0, X1, one, -v * X0, -v * X1, -v], -1)
    sw = jnp.sqrt(w)[:, None]
    A = jnp.concatenate([row1 * sw, row2 * sw], axis=0)
    if A.shape[0] < 9:  # static: pad so the SVD yields the 9th right singular vector
        A = jnp.concatenate([A, jnp.zeros((9 - A.shape[0], 9), A.dtype)], axis=0)
    _, _, Vt = jnp.linalg.svd(A, full_matrices=True)
    Hn = Vt[-1].reshape(3, 3)
    z = jnp.zeros_like(sX)
    o = jnp.ones_like(sX)
    To = jnp.stack(
        [jnp.stack([sX, z, -sX * mX[0]]), jnp.stack([z, sX, -sX * mX[1]]), jnp.stack([z, z, o])]
    )
    Ti_inv = jnp.stack(
        [jnp.stack([1 / sx, z, mx[0]]), jnp.stack([z, 1 / sx, mx[1]]), jnp.stack([z, z, o])]
    )
    return Ti_inv @ Hn @ To


def _square_homography(xy, half):
    """Exact homography taking the square corners (-h, h), (h, h), (h, -h), (-h, -h)
    to the normalised image points xy (4, 2): unit-square-to-quad map (Heckbert 1989)
    composed with the square-to-unit-square map."""
    x0, x1, x2, x3 = (xy[i, 0] for i in range(4))
    y0, y1, y2, y3 = (xy[i, 1] for i in range(4))
    sx = x0 - x1 + x2 - x3
    sy = y0 - y1 + y2 - y3
    dx1, dx2, dy1, dy2 = x1 - x2, x3 - x2, y1 - y2, y3 - y2
    den = dx1 * dy2 - dx2 * dy1
    g = _safe_div(sx * dy2 - dx2 * sy, den)
    h = _safe_div(dx1 * sy - sx * dy1, den)
    one = jnp.ones_like(g)
    Hu = jnp.stack(
        [
            jnp.stack([x1 - x0 + g * x1, x3 - x0 + h * x3, x0]),
            jnp.stack([y1 - y0 + g * y1, y3 - y0 + h * y3, y0]),
            jnp.stack([g, h, one]),
        ]
    )
    inv2h = _safe_div(one, 2 * half)
    zero = jnp.zeros_like(g)
    S = jnp.stack(
        [
            jnp.stack([inv2h, zero, 0.5 * one]),
            jnp.stack([zero, -inv2h, 0.5 * one]),
            jnp.stack([zero, zero, one]),
        ]
    )
    return Hu @ S


def _ippe_rotations(H):
    """The two IPPE rotations R_C_P for a homography H from plane (z = 0, origin at the
    point of interest) to normalised image coordinates (Collins & Bartoli 2014)."""
    H = H / jnp.where(H[2, 2] != 0, H[2, 2], 1.0)
    p, q = H[0, 2], H[1, 2]  # image of the plane origin
    j00 = H[0, 0] - H[2, 0] * p
    j01 = H[0, 1] - H[2, 1] * p
    j10 = H[1, 0] - H[2, 0] * q
    j11 = H[1, 1] - H[2, 1] * q

    # Rv: rotation taking the camera z-axis to the ray through (p, q, 1).
    n = jnp.sqrt(p * p + q * q + 1.0)
    ax, ay, az = p / n, q / n, 1.0 / n
    d = 1.0 / (1.0 + az)
    Rv = jnp.stack(
        [
            jnp.stack([1.0 - ax * ax * d, -ax * ay * d, ax]),
            jnp.stack([-ax * ay * d, 1.0 - ay * ay * d, ay]),
            jnp.stack([-ax, -ay, 1.0 - (ax * ax + ay * ay) * d]),
        ]
    )
    b00 = Rv[0, 0] - p * Rv[2, 0]
    b01 = Rv[0, 1] - p * Rv[2, 1]
    b10 = Rv[1, 0] - q * Rv[2, 0]
    b11 = Rv[1, 1] - q * Rv[2, 1]
    det = b00 * b11 - b01 * b10
    det = jnp.where(det != 0, det, 1.0)
    i00, i01, i10, i11 = b11 / det, -b01 / det, -b10 / det, b00 / det
    a00 = i00 * j00 + i01 * j10
    a01 = i00 * j01 + i01 * j11
    a10 = i10 * j00 + i11 * j10
    a11 = i10 * j01 + i11 * j11
    # Largest singular value of A.
    s00 = a00 * a00 + a01 * a01
    s01 = a00 * a10 + a01 * a11
    s11 = a10 * a10 + a11 * a11
    gamma2 = 0.5 * (s00 + s11 + jnp.sqrt((s00 - s11) ** 2 + 4.0 * s01 * s01))
    gamma = jnp.sqrt(jnp.where(gamma2 > 0, gamma2, 1.0))
    r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    c0 = jnp.sqrt(jnp.maximum(1.0 - r00 * r00 - r10 * r10, 0.0))
    c1 = jnp.sqrt(jnp.maximum(1.0 - r01 * r01 - r11 * r11, 0.0))
    c1 = jnp.where(r00 * r01 + r10 * r11 > 0, -c1, c1)

    def complete(c0, c1):
        col0 = jnp.stack([r00, r10, c0])
        col1 = jnp.stack([r01, r11, c1])
        return Rv @ jnp.stack([col0, col1, jnp.cross(col0, col1)], axis=-1)

    return complete(c0, c1), complete(-c0, -c1)


def _planar_starts(P, xy, w):
    """Both IPPE poses for the best-fit plane of P (exact for planar P), from its
    conditioned DLT homography. Returns (R (2, 3, 3), t (2, 3))."""
    c = _wmean(P, w)
    Pc = P - c
    cov = (Pc * w[:, None]).T @ Pc
    _, V = jnp.linalg.eigh(cov)  # ascending eigenvalues
    e1, e2 = V[:, 2], V[:, 1]
    B = jnp.stack([e1, e2, jnp.cross(e1, e2)], axis=-1)  # plane frame axes in X
    H = _homography_dlt(Pc @ B[:, :2], xy, w)
    Rs = jnp.stack(_ippe_rotations(H)) @ B.T
    return Rs, jax.vmap(lambda R: _translation_ls(R, P, xy, w))(Rs)


# --------------------------------------------------------------------------- #
# Single-problem solvers (vectorised below).
# --------------------------------------------------------------------------- #


def _pnp_single(K, P, uv, w, max_rms, *, iters, fast=False):
    dtype = P.dtype
    finite = _all_finite(P, uv, w) & jnp.all(w >= 0)
    K, K_ok = _sanitize_K(K)
    P, uv = _sanitize(P), _sanitize(uv)
    w, ws = _weights(w)
    P, uv = _park_unused(P, ws), _park_unused(uv, ws)
    enough = jnp.sum(w > 0) >= 4
    xy = _normalize_pixels(K, uv)
    spread = _spread_ok(P, ws) & _spread_ok(xy, ws)

    Rd, td = _dlt(P, xy, ws)
    Rp, tp = _posit(P, xy, ws)
    if fast:  # static: the non-planar starts only (DLT, POSIT), classic LM
        R0, t0 = jnp.stack([Rd, Rp]), jnp.stack([td, tp])
    else:
        Rh, th = _planar_starts(P, xy, ws)
        R0 = jnp.concatenate([jnp.stack([Rd, Rp]), Rh])
        t0 = jnp.concatenate([jnp.stack([td, tp]), th])
    Rs, ts, costs = _lm(K, P, uv, ws, R0, t0, iters, fast)
    k = jnp.argmin(costs)
    R, t, cost = Rs[k], ts[k], costs[k]

    rms = jnp.sqrt(cost / jnp.sum(ws))
    z = (P @ R.T + t)[:, 2]
    in_front = jnp.all((z > _MIN_DEPTH) | (w == 0))
    T = se3.make_unchecked(R, t)
    valid = finite & K_ok & enough & spread & in_front & (rms <= max_rms) & _all_finite(T)
    return jnp.where(valid, T, _placeholder(dtype)), valid


def _square_corners(side):
    h = 0.5 * side
    z = jnp.zeros_like(h)
    return jnp.stack(
        [jnp.stack([-h, h, z]), jnp.stack([h, h, z]), jnp.stack([h, -h, z]), jnp.stack([-h, -h, z])]
    )


def _quad_ok(uv):
    """Strictly convex, simple quad (either orientation) that is not seen edge-on."""
    e = jnp.roll(uv, -1, axis=0) - uv  # edges i -> i+1
    en = jnp.roll(e, -1, axis=0)
    cross = e[:, 0] * en[:, 1] - e[:, 1] * en[:, 0]
    lens = jnp.linalg.norm(e, axis=-1)
    sin = _safe_div(cross, lens * jnp.roll(lens, -1))
    convex = jnp.all(sin > _MIN_CORNER_SIN) | jnp.all(sin < -_MIN_CORNER_SIN)
    area = 0.5 * jnp.abs(
        jnp.sum(uv[:, 0] * jnp.roll(uv[:, 1], -1) - jnp.roll(uv[:, 0], -1) * uv[:, 1])
    )
    perim = jnp.sum(lens)
    squareness = _safe_div(16.0 * area, perim * perim)
    return convex & (squareness >= _MIN_SQUARENESS)


def _pnp_square_single(K, side, uv, max_rms, *, iters):
    dtype = uv.dtype
    finite = _all_finite(uv, side) & (side > 0)
    K, K_ok = _sanitize_K(K)
    uv = _sanitize(uv)
    side = jnp.where(jnp.isfinite(side) & (side > 0), side, 1.0)
    xy = _normalize_pixels(K, uv)
    P = _square_corners(side)
    w = jnp.ones((4,), dtype)

    Ra, Rb = _ippe_rotations(_square_homography(xy, 0.5 * side))
    R0 = jnp.stack([Ra, Rb])
    t0 = jnp.stack([_translation_ls(Ra, P, xy, w), _translation_ls(Rb, P, xy, w)])
    Rs, ts, costs = _lm(K, P, uv, w, R0, t0, iters)
    swap = costs[1] < costs[0]
    order = jnp.where(swap, jnp.array([1, 0]), jnp.array([0, 1]))
    Ts = se3.make_unchecked(Rs[order], ts[order])
    cost = costs[order[0]]

    rms = jnp.sqrt(cost / 4.0)
    z = (P @ Ts[0, :3, :3].T + Ts[0, :3, 3])[:, 2]
    valid = (
        finite & K_ok & _quad_ok(uv) & jnp.all(z > _MIN_DEPTH) & (rms <= max_rms) & _all_finite(Ts)
    )
    ph = _placeholder(dtype)
    return jnp.where(valid, Ts[0], ph), jnp.where(valid, Ts[1], ph), valid


def register_single(P, Q, w):
    dtype = P.dtype
    finite = _all_finite(P, Q, w) & jnp.all(w >= 0)
    P, Q = _sanitize(P), _sanitize(Q)
    w, ws = _weights(w)
    P, Q = _park_unused(P, ws), _park_unused(Q, ws)
    enough = jnp.sum(w > 0) >= 3
    spread = _spread_ok(P, ws) & _spread_ok(Q, ws)
    R, t = _kabsch(P, Q, ws)
    T = se3.make_unchecked(R, t)
    valid = finite & enough & spread & _all_finite(T)
    return jnp.where(valid, T, _placeholder(dtype)), valid


# --------------------------------------------------------------------------- #
# Private batched twins (no checks; for use inside other jitted code).
# --------------------------------------------------------------------------- #


@functools.partial(jax.jit, static_argnames=("iters", "fast"))
def pnp_unchecked(K, points_X, uv, weights, max_rms_px=2.0, *, iters: int = 15, fast: bool = False):
    """Batched PnP without input checks. Returns (T_C_X (..., 4, 4), valid (...))."""
    f = functools.partial(_pnp_single, iters=iters, fast=fast)
    max_rms_px = jnp.asarray(max_rms_px, dtype=points_X.dtype)
    return jnp.vectorize(f, signature="(3,3),(n,3),(n,2),(n),()->(4,4),()")(
        K, points_X, uv, weights, max_rms_px
    )


@functools.partial(jax.jit, static_argnames=("iters",))
def _pnp_square(K, side, uv, max_rms_px=2.0, *, iters: int = 15):
    """Batched square-marker IPPE without input checks: (T_C_M, T_C_M_alt, valid)."""
    f = functools.partial(_pnp_square_single, iters=iters)
    max_rms_px = jnp.asarray(max_rms_px, dtype=uv.dtype)
    return jnp.vectorize(f, signature="(3,3),(),(4,2),()->(4,4),(4,4),()")(K, side, uv, max_rms_px)


@jax.jit
def register_unchecked(P, Q, weights):
    """Batched weighted rigid registration without input checks: (T_Q_P, valid)."""
    return jnp.vectorize(register_single, signature="(n,3),(n,3),(n)->(4,4),()")(P, Q, weights)


# --------------------------------------------------------------------------- #
# Input checking and public API.
# --------------------------------------------------------------------------- #


def _arg(name, x, trailing):
    x = se3.as_float(check_shape(name, x, trailing))
    check_finite(name, x)
    return x


def _check_n(name, x, n, axis):
    if x.shape[axis] != n:
        raise ValueError(
            f"{name}: expected {n} points (to match the other inputs), got shape {x.shape}"
        )


def _check_weights(weights, n, dtype):
    if weights is None:
        return jnp.ones((n,), dtype)
    weights = _arg("weights", weights, (None,))
    _check_n("weights", weights, n, -1)
    a = concrete_numpy(weights)
    if a is not None and np.any(a < 0):
        raise ValueError("weights: must be >= 0")
    return weights


def _check_iters(iters):
    return check_int("iters", iters, minimum=0)


def _common(*xs):
    dtype = jnp.result_type(*xs)
    return tuple(jnp.asarray(x, dtype) for x in xs)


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
    iters = _check_iters(iters)
    max_rms_px = check_real("max_rms_px", max_rms_px, positive=True, finite=False)
    K = _arg("K", K, (3, 3))
    points_X = _arg("points_X", points_X, (None, 3))
    uv = _arg("uv", uv, (None, 2))
    n = points_X.shape[-2]
    _check_n("uv", uv, n, -2)
    weights = _check_weights(weights, n, points_X.dtype)
    K, points_X, uv, weights = _common(K, points_X, uv, weights)
    return pnp_unchecked(K, points_X, uv, weights, max_rms_px, iters=iters, fast=bool(fast))


def pnp_square(K, side, uv, *, iters: int = 15, max_rms_px: float = 2.0):
    """Pose of a square marker from its 4 corner pixels (IPPE, like OpenCV's
    ``SOLVEPNP_IPPE_SQUARE``). Returns ``(T_C_M, T_C_M_alt, valid)``.

    ``K`` (..., 3, 3) intrinsics, ``side`` (...,) or scalar marker side length (m),
    ``uv`` (..., 4, 2) the pixels of the corners, in OpenCV's IPPE_SQUARE order: marker
    points ``(-s/2, s/2, 0)``, ``(s/2, s/2, 0)``, ``(s/2, -s/2, 0)``, ``(-s/2, -s/2, 0)``
    (top-left, top-right, bottom-right, bottom-left seen from the front, +z towards the
    camera). Batch dims broadcast.

    Method: the exact homography of the 4 corners gives, by IPPE (Collins & Bartoli 2014),
    the two poses of the planar two-fold ambiguity; each is refined by ``iters``
    Levenberg-Marquardt steps on the pixel reprojection error (``iters=0`` returns plain
    IPPE, which matches OpenCV's ``SOLVEPNP_IPPE_SQUARE``, itself unrefined). The two
    are sorted by reprojection error, lowest first (``T_C_M``); they coincide when the
    ambiguity collapses.

    ``valid`` (...,) is False for non-finite input, ``side <= 0``, a singular ``K``,
    corners that do not form a strictly convex simple quad (collinear, out of order,
    self-intersecting; either winding is accepted), a marker seen edge-on (quad area below
    2% of a square of equal perimeter), a best pose with a corner at or behind the camera,
    or a reprojection RMS (per corner, pixels) above ``max_rms_px``. Then both poses are
    the placeholder (identity, ``t = (0, 0, 1)``); never NaN. Concrete non-finite input or
    ``side <= 0`` raise ``ValueError``.
    """
    iters = _check_iters(iters)
    max_rms_px = check_real("max_rms_px", max_rms_px, positive=True, finite=False)
    K = _arg("K", K, (3, 3))
    side = _arg("side", side, ())
    a = concrete_numpy(side)
    if a is not None and np.any(a <= 0):
        raise ValueError("side: must be > 0")
    uv = _arg("uv", uv, (4, 2))
    K, side, uv = _common(K, side, uv)
    return _pnp_square(K, side, uv, max_rms_px, iters=iters)


def register(P, Q, weights=None):
    """Weighted rigid registration: ``T_Q_P`` minimising ``sum_i w_i ||T p_i - q_i||^2``.

    ``P``, ``Q`` (..., N, 3) corresponding points in frames P and Q, ``weights`` (..., N)
    optional (0 ignores a point; default ones); batch dims broadcast. Returns ``(T_Q_P
    (..., 4, 4), valid (...,))``.

    Method: Kabsch / Umeyama (1991) without scale: weighted centroids, SVD of the weighted
    cross-covariance, determinant-corrected so the result is a proper rotation.
    ``valid`` is False for non-finite input, negative weights, fewer than 3 points with
    weight > 0, or collinear/coincident ``P`` or ``Q`` (rotation not unique); then
    ``T_Q_P`` is the placeholder (identity, ``t = (0, 0, 1)``). Concrete non-finite input
    or negative weights raise ``ValueError``.
    """
    P = _arg("P", P, (None, 3))
    Q = _arg("Q", Q, (None, 3))
    n = P.shape[-2]
    _check_n("Q", Q, n, -2)
    weights = _check_weights(weights, n, P.dtype)
    P, Q, weights = _common(P, Q, weights)
    return register_unchecked(P, Q, weights)
