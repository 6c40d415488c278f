"""Multi-pose calibration and classic hand-eye solvers (eye-to-hand, marker on the hand).

Frames: R robot base, E end-effector, C camera (fixed in the world, eye-to-hand), M a
marker rigidly attached to E. ``T_a_b`` is the pose of frame b in a. Every function is
pure, batched over leading dims (independent problems) and jittable. Inputs are checked at
the Python boundary (``ValueError`` naming the argument); inside ``jit`` bad input gives
``valid = False`` and a finite placeholder (identity), never NaN.

Model (K poses k)::

    T_C_M_k = T_C_R @ T_R_E_k @ T_E_M          (unknowns T_C_R and T_E_M)

Mapping to the classic ``A X = X B`` (used by tsai, park, horaud, daniilidis, andreff):
unknown ``X = T_R_C = inv(T_C_R)``, and ``T_E_R_k @ X @ T_C_M_k = T_E_M`` is constant, so
for every pair ``i < j`` (all K(K-1)/2 pairs, as OpenCV does)::

    A_ij = T_R_E_j @ inv(T_R_E_i)      (hand motion, seen in the base)
    B_ij = T_C_M_j @ inv(T_C_M_i)      (marker motion, seen in the camera)
    A_ij @ X = X @ B_ij

This is exactly OpenCV's eye-in-hand system with ``gripper2base = inv(T_R_E_k)`` and
``target2cam = T_C_M_k``: ``cv2.calibrateHandEye`` then returns "cam2gripper" = ``T_R_C``.
After ``X`` is found, ``T_E_M`` is the chordal mean over k of ``inv(T_R_E_k) @ X @ T_C_M_k``.

Robot-world methods (shah, li) solve ``A_k Y = Z B_k`` for both unknowns at once with
``A_k = T_C_M_k``, ``B_k = T_R_E_k``, ``Y = T_M_E``, ``Z = T_C_R``. In OpenCV terms
(``cv2.calibrateRobotWorldHandEye``): ``world2cam = T_C_M_k``, ``base2gripper = T_R_E_k``;
it returns ``base2world = T_M_E`` (so ``T_E_M`` is its inverse) and ``gripper2cam = T_C_R``.

Degenerate and ill-conditioned input (docs/handeye.md): ``valid`` is computed from the
data, never from a truth, per method and in the input's precision (eps), so that on
noise-free data a valid answer is right to about sqrt(eps) (f32 3.5e-4, f64 1.5e-8; rad, m):

* every input pose must pass ``_checks.transform_p`` (finite, rotation within the dtype's
  tolerance, last row 0 0 0 1), K >= 3, and the answer must be finite;
* motion spread: with s1 the second singular value (rms) of the pair motion vectors
  2 q_xyz (hand and marker, the smaller) and L the largest translation (m), the predicted
  rounding error ``c * eps * ((1 + L) / s1) ** 3`` must not exceed sqrt(eps), ``c`` per
  method and dtype in ``COND_LIMITS`` (twice the envelope measured by
  ``benchmarks/hand_eye_conditioning.py``). This flags pure translations, parallel axes and
  motions too small for the precision (in float32 s1 below 0.04-0.14 rad for L = 1 m);
* tsai, park, horaud and daniilidis read a sign off each pair (quaternion, rotation
  vector), set by rounding where the pair's angle is near 180 degrees: pairs with
  |w| = |cos(angle / 2)| <= sqrt(eps) (hand or marker) get zero weight, and the spread test
  runs on the remaining pairs (so I, Rx(π), Ry(π), Rz(π) is flagged for them, while andreff
  and li, which read no sign, solve it). Without such pairs the answer is bit for bit the
  unweighted one;
* tsai also needs eps * cond(N) <= 1e-2 for its 3x3 normal matrix N (singular when the
  unknown R_X is a 180-degree rotation), shah a gap K^2 - s_2^2 > sqrt(eps) K^2 below the
  top singular value of its Kronecker sum.

Quaternion signs are canonicalised (w >= 0) so sign flips of the input do not matter.
Tsai, Horaud and Daniilidis then read each pair's marker-motion sign against a first,
sign-free estimate of R_X (andreff), so noise cannot flip one pair near 180 degrees
against the rest (``_pair_signs``; ``tests/test_hand_eye.py`` has the recordings where
that put an answer flagged valid 35-39 mm off).

``pair_angles`` selects the pairs the AX = XB methods solve on (rotation and translation)
by the angle both motions turn; the conditioning runs on the selected pairs.
``OPENCV_TSAI_PAIR_ANGLES`` is OpenCV's selection for Tsai (since 4.10); the default reads
every pair (docs/handeye.md measures both).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import (
    check_finite,
    check_int,
    check_real,
    check_shape,
    check_transform,
    concrete_numpy,
    finite_p,
    transform_p,
)
from squeeze_jax.geometry.solvers import register_single

__all__ = ["calibrate_multi", "hand_eye", "refine", "HAND_EYE_METHODS", "OPENCV_TSAI_PAIR_ANGLES"]

HAND_EYE_METHODS = ("tsai", "park", "horaud", "daniilidis", "andreff", "shah", "li")
_MULTI_METHODS = ("points", "chordal")
# Conditioning (see the module docstring and docs/handeye.md). The rounding error of every
# method's answer (rad and m) is below ``c * eps * ((1 + L) / s1) ** 3``, s1 the second
# singular value (rms) of the pair motion vectors 2 q_xyz (rad), L the largest translation
# in the data (m); ``valid`` is False where that prediction exceeds ``sqrt(eps)`` (f32
# 3.5e-4, f64 1.5e-8). c (float32, float64) is twice the largest error / (eps * model)
# measured by ``python benchmarks/hand_eye_conditioning.py`` on noise-free tiny,
# anisotropic and generic motion sets (K = 5, 10, 20).
COND_LIMITS = {
    "tsai": (0.13, 1.0),
    "park": (0.04, 0.1),
    "horaud": (0.12, 0.15),
    "daniilidis": (0.2, 0.08),
    "andreff": (0.03, 0.07),
    "shah": (0.5, 0.6),
    "li": (0.9, 60.0),
}
# Methods that read a sign off each pair's motion (quaternion: tsai, horaud, daniilidis;
# rotation vector: park). A pair's sign is set by rounding where its angle is within
# ~eps of 180 deg (w = cos(angle / 2) ~ 0); such pairs get zero weight.
_PAIR_SIGN = ("tsai", "park", "horaud", "daniilidis")
_TSAI_COND = 1e-2  # eps * cond(N) above which Tsai's normal matrix is singular (R_X ~ 180 deg)
# The pairs OpenCV's Tsai keeps (calibrateHandEye since 4.10): both motions' Tsai vectors
# |P| = 2 sin(angle / 2) within [0.3, 1.7], i.e. angles within [17.25, 116.42] deg. Passed
# as ``hand_eye(..., pair_angles=OPENCV_TSAI_PAIR_ANGLES)`` ours gives OpenCV's answer.
OPENCV_TSAI_PAIR_ANGLES = (2.0 * float(np.arcsin(0.15)), 2.0 * float(np.arcsin(0.85)))


# --------------------------------------------------------------------------- #
# Small helpers (single problem).
# --------------------------------------------------------------------------- #


def _mT(x):
    return jnp.swapaxes(x, -1, -2)


def _after(x, *deps):
    """``x``, but only once ``deps`` are computed (``lax.optimization_barrier``).

    Orders independent LAPACK calls (SVD, eigh, LU) one after the other. jaxlib's CPU
    LAPACK kernels split a batch over the intra-op thread pool; two of them running at
    once on a 2-core machine can each wait for the other's threads and deadlock (seen
    with ``method="shah"`` at 1000 problems). Costs nothing measurable.
    """
    return jax.lax.optimization_barrier((x, deps))[0]


def _rigid(T):
    """``_checks.transform_p`` of every pose in ``T`` (..., 4, 4), ANDed to one flag."""
    return jnp.all(transform_p(T))


def _sanitize_T(T):
    """``T`` with every non-finite pose replaced by the identity (keeps the solvers NaN-free).

    Finite but non-rigid poses pass through: ``_rigid`` flags them and the placeholders mask
    the answer. (Sanitising by ``transform_p`` changes XLA's fusion of shah's float32 program
    and its answers by ~30 ulp; this keeps the shipped reports bit for bit.)"""
    ok = jnp.isfinite(T).all(axis=(-1, -2), keepdims=True)
    return jnp.where(ok, T, jnp.eye(4, dtype=T.dtype))


def _eps(dtype) -> float:
    return float(np.finfo(dtype).eps)


def _rel(T):
    """T_j @ inv(T_i) for all K(K-1)/2 pairs i < j, as blocks (R_j R_i^T, t_j - R_ij t_i).

    The pairs are built from static slices (offset d = j - i), not a gather, which XLA
    on CPU runs several times faster. Rigid products go through their 3x3 blocks: XLA on
    CPU runs batched 4x4 dots about 50x slower than 3x3 ones (measured, jax 0.10).
    """
    R, t = T[..., :3, :3], T[..., :3, 3]
    K = T.shape[-3]
    Rj = jnp.concatenate([R[..., d:, :, :] for d in range(1, K)], axis=-3)
    Ri = jnp.concatenate([R[..., : K - d, :, :] for d in range(1, K)], axis=-3)
    tj = jnp.concatenate([t[..., d:, :] for d in range(1, K)], axis=-2)
    ti = jnp.concatenate([t[..., : K - d, :] for d in range(1, K)], axis=-2)
    R_ij = Rj @ _mT(Ri)
    t_ij = tj - jnp.sum(R_ij * ti[..., None, :], axis=-1)
    return R_ij, t_ij


def _rigid_mm(T, U):
    """T @ U for rigid 4x4 transforms via their 3x3 blocks (see ``_rel``)."""
    R = T[..., :3, :3] @ U[..., :3, :3]
    t = jnp.sum(T[..., :3, :3] * U[..., None, :3, 3], axis=-1) + T[..., :3, 3]
    return se3.make_unchecked(R, t)


def _chordal_mean(T, w=None):
    """Chordal L2 mean (SVD projection of the weighted rotation sum, mean translation)."""
    if w is None:
        w = jnp.ones(T.shape[:-2], T.dtype)
    w = w / jnp.sum(w)
    R = se3.project_to_so3_unchecked(jnp.einsum("k,kab->ab", w, T[:, :3, :3]))
    t = jnp.einsum("k,ka->a", w, T[:, :3, 3])
    return se3.make_unchecked(R, t)


def _quat_mul_L(q):
    """Matrix L(q) with q * p = L(q) p (scalar-first)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([w, -x, -y, -z], -1),
            jnp.stack([x, w, -z, y], -1),
            jnp.stack([y, z, w, -x], -1),
            jnp.stack([z, -y, x, w], -1),
        ],
        -2,
    )


def _quat_mul_R(q):
    """Matrix R(q) with p * q = R(q) p (scalar-first)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([w, -x, -y, -z], -1),
            jnp.stack([x, w, z, -y], -1),
            jnp.stack([y, -z, w, x], -1),
            jnp.stack([z, y, -x, w], -1),
        ],
        -2,
    )


def _solve3(N, b):
    """x = N^-1 b for one 3x3 system by the adjugate (Cramer's rule).

    Batched over problems, this element-wise form runs several times faster on CPU than
    the LAPACK call behind ``jnp.linalg.solve``. A singular N gives a non-finite x, which
    the callers flag as invalid.
    """
    c0, c1, c2 = N[:, 0], N[:, 1], N[:, 2]
    adj = jnp.stack([jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)])  # rows
    det = jnp.dot(c0, adj[0])
    return (adj @ b) / det


def _solve3_cond(N, b):
    """``_solve3`` and the condition estimate ||N||_F ||adj N||_F / |det N| (>= cond_2 N)."""
    c0, c1, c2 = N[:, 0], N[:, 1], N[:, 2]
    adj = jnp.stack([jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)])  # rows
    det = jnp.dot(c0, adj[0])
    cond = jnp.sqrt(jnp.sum(N * N) * jnp.sum(adj * adj)) / jnp.abs(det)
    return (adj @ b) / det, cond


def _gram(X, y=None):
    """sum_p X_p^T X_p (and sum_p X_p^T y_p) for stacked blocks X (P, r, n), y (P, r).

    Written as one contraction over the P*r stacked rows: XLA on CPU runs the equivalent
    two-index contraction (``einsum("pba,pbc->ac")``) batched over problems ~8x slower
    (measured, jax 0.10).
    """
    Xr = X.reshape(-1, X.shape[-1])
    G = Xr.T @ Xr
    return G if y is None else (G, Xr.T @ y.reshape(-1))


def _translation_ls(RA, tA, tB, RX, wt=None):
    """t_X minimising sum ||(R_A - I) t_X - (R_X t_B - t_A)||^2 (pair weights ``wt``)."""
    C = RA - jnp.eye(3, dtype=RA.dtype)
    d = tB @ RX.T - tA
    if wt is not None:
        C, d = C * wt[:, None, None], d * wt[:, None]
    N, b = _gram(C, d)
    return _solve3(N, b)


def _spread(a, keep=None):
    """(s1, s2): the 2nd and 3rd singular values (rms) of the (P, 3) motion vectors ``a``
    (rows with ``keep`` False left out). s1 > 0 iff the motions rotate about >= 2 axes."""
    if keep is not None:
        a = jnp.where(keep[:, None], a, 0.0)
        n = jnp.maximum(jnp.sum(keep), 1).astype(a.dtype)
    else:
        n = a.shape[0]
    s = jnp.sqrt(jnp.clip(jnp.linalg.eigvalsh(a.T @ a / n), 0.0))  # ascending
    return s[1], s[2]


def _pair_quat(R):
    """(w, v) of every pair motion R_j R_i^T (i < j) from the K poses' rotations ``R``:
    w = cos(θ/2) and v = 2 q_xyz = 2 sin(θ/2) axis, up to a common sign.

    v is ≈ the rotation vector for small θ and well defined up to sign at 180° (the Gram
    matrix in ``_spread`` ignores the sign); cheaper than the log map. q_j ⊗ conj(q_i) is
    bilinear in the poses' quaternions, so K conversions replace K(K-1)/2 matrix products
    and conversions; its rounding error is ~eps, so |w| tells a pair near 180° reliably.
    """
    q = se3.matrix_to_quat_unchecked(R)
    K = R.shape[0]
    qj = jnp.concatenate([q[d:] for d in range(1, K)])
    qi = jnp.concatenate([q[: K - d] for d in range(1, K)])
    wj, vj, wi, vi = qj[:, :1], qj[:, 1:], qi[:, :1], qi[:, 1:]
    w = wj[:, 0] * wi[:, 0] + jnp.sum(vj * vi, axis=-1)
    return w, 2.0 * (wi * vj - wj * vi - jnp.cross(vj, vi))


def _pair_axes(R):
    """v = 2 q_xyz of every pair motion (see ``_pair_quat``)."""
    return _pair_quat(R)[1]


# --------------------------------------------------------------------------- #
# AX = XB rotation solvers: (R_A, t_A, R_B, t_B) per pair -> X.
# --------------------------------------------------------------------------- #


def _rot_from_mrp2(P):
    """Rotation from Tsai's vector P = 2 sin(theta/2) axis."""
    n2 = jnp.sum(P * P)
    eye = jnp.eye(3, dtype=P.dtype)
    return (1 - 0.5 * n2) * eye + 0.5 * (
        jnp.outer(P, P) + jnp.sqrt(jnp.maximum(4 - n2, 0.0)) * se3.hat(P)
    )


# The pair-sign methods take ``w`` (P,): 1 for a pair used for the rotation, 0 for one left
# out (near 180 degrees, see ``_conditioning``). Multiplying by 1.0 is exact, so a set without
# such pairs gives bit for bit the unweighted answer. Every solver returns (R_X, t_X, ok)
# with ``ok`` its own conditioning test (True where it has none).


def _tsai(RA, tA, RB, tB, w, sb=None, wt=None):
    qa, qb = se3.matrix_to_quat_unchecked(RA), se3.matrix_to_quat_unchecked(RB)
    qb = qb if sb is None else qb * sb[:, None]
    Pg, Pc = 2 * qa[:, 1:], 2 * qb[:, 1:]
    w = w[:, None]  # weighting the vectors (not the 3x3 blocks) is cheaper and as exact
    S = se3.hat((Pg + Pc) * w)
    d = (Pc - Pg) * w
    N, b = _gram(S, d)
    Pp, cond = _solve3_cond(N, b)
    P = 2 * Pp / jnp.sqrt(1 + jnp.sum(Pp * Pp))
    RX = _rot_from_mrp2(P)
    # Tsai's own singularity: at R_X = 180 deg every Pg + Pc is parallel to its axis and N
    # is singular (the modified Rodrigues vector Pp = tan(θ/2) axis is infinite).
    ok = _eps(RA.dtype) * cond <= _TSAI_COND
    return RX, _translation_ls(RA, tA, tB, RX, wt), ok


def _park(RA, tA, RB, tB, w, wt=None):
    a, b = se3.log_so3_unchecked(RA), se3.log_so3_unchecked(RB)
    M = jnp.einsum("pa,pb->ab", b * w[:, None], a)  # sum beta alpha^T
    RX = se3.project_to_so3_unchecked(M.T)
    return RX, _translation_ls(RA, tA, tB, RX, wt), jnp.array(True)


def _horaud(RA, tA, RB, tB, w, sb=None, wt=None):
    qa, qb = se3.matrix_to_quat_unchecked(RA), se3.matrix_to_quat_unchecked(RB)
    qb = qb if sb is None else qb * sb[:, None]
    D = _quat_mul_L(qa * w[:, None]) - _quat_mul_R(qb * w[:, None])  # linear in (qa, qb)
    S = _gram(D)
    _, V = jnp.linalg.eigh(S)
    RX = se3.quat_to_matrix_unchecked(V[:, 0])
    return RX, _translation_ls(RA, tA, tB, RX, wt), jnp.array(True)


def _andreff(RA, tA, RB, tB, w=None, wt=None):
    dt = RA.dtype
    P = RA.shape[0]
    eye3, eye9 = jnp.eye(3, dtype=dt), jnp.eye(9, dtype=dt)
    kr = jnp.einsum("pac,pbd->pabcd", RA, RB).reshape(P, 9, 9)  # kron(R_A, R_B)
    top = jnp.concatenate([eye9 - kr, jnp.zeros((P, 9, 3), dt)], axis=-1)
    kt = jnp.einsum("ac,pd->pacd", eye3, tB).reshape(P, 3, 9)  # kron(I, t_B^T)
    bot = jnp.concatenate([kt, eye3 - RA], axis=-1)
    A = jnp.concatenate([top, bot], axis=-2)
    rhs = jnp.concatenate([jnp.zeros((P, 9), dt), tA], axis=-1)
    if wt is not None:  # each pair's 12 rows
        A, rhs = A * wt[:, None, None], rhs * wt[:, None]
    A, rhs = A.reshape(P * 12, 12), rhs.reshape(P * 12)
    x = jnp.linalg.solve(A.T @ A + 1e-300 * jnp.eye(12, dtype=dt), A.T @ rhs)
    R = x[:9].reshape(3, 3)
    det = se3.det3(R)
    det = jnp.where(det == 0, 1.0, det)
    R = R * (jnp.sign(det) / jnp.abs(det) ** (1.0 / 3.0))
    return se3.project_to_so3_unchecked(R), x[9:], jnp.array(True)


def _eigh2(Q):
    """Eigen-decomposition of a symmetric 2x2 matrix in closed form (ascending), no LAPACK.

    The top eigenvector is whichever of (b, mu1 - a) and (mu1 - c, b) is longer, the other
    its perpendicular; a multiple of the identity gives the standard basis.
    """
    a, b, c = Q[0, 0], Q[0, 1], Q[1, 1]
    m, r = 0.5 * (a + c), jnp.sqrt((0.5 * (a - c)) ** 2 + b * b)
    mu1 = m + r
    v1, v2 = jnp.stack([b, mu1 - a]), jnp.stack([mu1 - c, b])
    n1, n2 = jnp.sum(v1 * v1), jnp.sum(v2 * v2)
    v, n = jnp.where(n1 >= n2, v1, v2), jnp.maximum(n1, n2)
    e1 = jnp.where(n > 0, v / jnp.sqrt(jnp.where(n > 0, n, 1.0)), jnp.array([1.0, 0.0], Q.dtype))
    e0 = jnp.stack([-e1[1], e1[0]])
    return jnp.stack([m - r, mu1]), jnp.stack([e0, e1], axis=-1)


def _dual_quat(R, t):
    q = se3.matrix_to_quat_unchecked(R)
    tq = jnp.concatenate([jnp.zeros_like(t[..., :1]), t], axis=-1)
    qd = 0.5 * jnp.einsum("...ab,...b->...a", _quat_mul_R(q), tq)  # 0.5 * t * q
    return q, qd


def _daniilidis(RA, tA, RB, tB, w, sb=None, wt=None):
    # ``wt`` is taken for the common call only: ``w`` already weighs the joint solve.
    # Daniilidis Eq. 31 (as OpenCV): per pair the 6 vector rows
    # [a - b, [a + b]x, 0, 0; a' - b', [a' + b']x, a - b, [a + b]x] (q, q') = 0.
    a, ad = _dual_quat(RA, tA)
    b, bd = _dual_quat(RB, tB)
    if sb is not None:
        b, bd = b * sb[:, None], bd * sb[:, None]

    def block(p, q):
        return jnp.concatenate([(p - q)[..., 1:, None], se3.hat(p[..., 1:] + q[..., 1:])], -1)

    a, ad, b, bd = (x * w[:, None] for x in (a, ad, b, bd))  # block() is linear in them
    D, Dd = block(a, b), block(ad, bd)
    # S = M^T M for M = [[D, 0], [Dd, D]], from the Gram matrix of [D | Dd].
    G = _gram(jnp.concatenate([D, Dd], axis=-1))
    A, B, C = G[:4, :4], G[:4, 4:], G[4:, 4:]  # D^T D, D^T Dd, Dd^T Dd
    S = jnp.block([[A + C, B.T], [B, A]])
    _, V = jnp.linalg.eigh(S)
    v1, v2 = V[:, 0], V[:, 1]
    u = jnp.stack([v1[:4], v2[:4]])  # real parts
    w = jnp.stack([v1[4:], v2[4:]])  # dual parts
    Q = 0.5 * (u @ w.T + w @ u.T)  # lambda^T Q lambda = q . q'
    U = u @ u.T  # lambda^T U lambda = |q|^2
    mu, E = _eigh2(Q)
    lam = [
        jnp.sqrt(jnp.maximum(mu[1], 0.0)) * E[:, 0]
        + s * jnp.sqrt(jnp.maximum(-mu[0], 0.0)) * E[:, 1]
        for s in (1.0, -1.0)
    ]
    n = [lm @ U @ lm for lm in lam]
    lm = jnp.where(n[0] >= n[1], lam[0], lam[1])
    nn = jnp.maximum(jnp.maximum(n[0], n[1]), jnp.finfo(RA.dtype).tiny)
    lm = lm / jnp.sqrt(nn)
    q = lm @ u
    qd = lm @ w
    RX = se3.quat_to_matrix_unchecked(q)
    qc = q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)
    t = 2.0 * (_quat_mul_R(qc) @ qd)[1:]  # 2 q' q*
    return RX, t, jnp.array(True)


_AXXB = {
    "tsai": _tsai,
    "park": _park,
    "horaud": _horaud,
    "andreff": _andreff,
    "daniilidis": _daniilidis,
}
# The quaternion methods need q_A = q_X q_B conj(q_X) with one sign per pair. Each pair's
# quaternions come canonicalised (w >= 0) on their own, which is that sign except near 180
# degrees, where w ~ 0 and measurement noise can flip w_B against w_A: one flipped pair
# corrupts its equations, and was measured to put Tsai's and Daniilidis' answer (OpenCV's
# Daniilidis too) 5-6 cm off on recordings with 0.5 mm / 0.05 deg noise. The sign of q_B is
# therefore read against a first estimate of R_X from a method that reads no sign (andreff):
# flipped where v_A . (R_X0 v_B) < 0 for a pair turning by more than 90 degrees.
_QUAT_SIGN = ("tsai", "horaud", "daniilidis")


def _pair_signs(RA, tA, RB, tB):
    """(P,) +-1: the sign that makes each pair's q_B consistent with its q_A."""
    RX0 = _andreff(RA, tA, RB, tB)[0]
    qa, qb = se3.matrix_to_quat_unchecked(RA), se3.matrix_to_quat_unchecked(RB)
    dot = jnp.einsum("pa,ab,pb->p", qa[:, 1:], RX0, qb[:, 1:])
    wide = jnp.minimum(jnp.abs(qa[:, 0]), jnp.abs(qb[:, 0])) < np.sqrt(0.5)
    return jnp.where(wide & (dot < 0), -1.0, 1.0).astype(RA.dtype)


# --------------------------------------------------------------------------- #
# Robot-world AY = ZB (A_k = T_C_M_k, B_k = T_R_E_k, Y = T_M_E, Z = T_C_R).
# --------------------------------------------------------------------------- #


def _normalise_rot(R, iters=8):
    """The rotation nearest to ``±R`` (``R`` a scaled, noisy rotation; the sign is free).

    Newton's iteration for the orthogonal polar factor with determinant scaling (Higham,
    "Computing the polar decomposition", 1986): X <- (g X + (g X)^-T) / 2, g = |det X|^-1/3,
    with the 3x3 inverse by cofactors. From the det-normalised start it converges to
    machine precision within 6 steps even for far-from-orthogonal input (measured against
    the SVD projection on random 3x3 matrices, noise up to 3x the rotation), and runs ~8x
    faster batched on CPU than ``jnp.linalg.svd``. A singular ``R`` gives non-finite output,
    which the callers flag.
    """
    det = se3.det3(R)
    X = R * (jnp.sign(det) / jnp.abs(det) ** (1.0 / 3.0))
    for _ in range(iters):
        c0, c1, c2 = X[:, 0], X[:, 1], X[:, 2]
        cof = jnp.stack([jnp.cross(c1, c2), jnp.cross(c2, c0), jnp.cross(c0, c1)], axis=-1)
        d = jnp.dot(c0, cof[:, 0])
        g = jnp.abs(d) ** (-1.0 / 3.0)
        X = 0.5 * (g * X + cof / (g * d))
    return X


def _rw_translation(RA, tA, RB, tB, RY, RZ):
    """t_Y, t_Z minimising sum_k ||R_A,k t_Y - t_Z - d_k||^2, d_k = R_Z t_B,k - t_A,k.

    The 6x6 normal equations reduce in closed form (R_A^T R_A = I): with M = sum R_A,k,
    D = sum d_k, b = sum R_A,k^T d_k, (K I - M^T M / K) t_Y = b - M^T D / K and
    t_Z = (M t_Y - D) / K; one 3x3 solve, no LAPACK call.
    """
    K = RA.shape[0]
    d = tB @ RZ.T - tA
    M = jnp.sum(RA, axis=0)
    D = jnp.sum(d, axis=0)
    b = jnp.einsum("kba,kb->a", RA, d)
    S = K * jnp.eye(3, dtype=RA.dtype) - M.T @ M / K
    tY = _solve3(S, b - M.T @ D / K)
    return tY, (M @ tY - D) / K


def _shah(RA, tA, RB, tB):
    """Shah (2013): R_Y from the top singular vector of T = sum_k kron(R_B,k, R_A,k).

    R_A R_Y R_B^T = R_Z; column-major vec: kron(R_B, R_A) vec(R_Y) = vec(R_Z), so vec(R_Y)
    is T's top right singular vector (singular value K when noise-free) and
    vec(R_Z) = T vec(R_Y) / K. Computed from ``eigh(T^T T)`` (~2x faster batched on CPU
    than the SVD; the gap K^2 - s_2^2 keeps the top eigenvector well conditioned).
    """
    K = RA.shape[0]
    T = jnp.einsum("kac,kbd->abcd", RB, RA).reshape(9, 9)
    w, V = jnp.linalg.eigh(T.T @ T)  # ascending
    v = V[:, -1]
    RY = _normalise_rot(v.reshape(3, 3).T)
    RZ = _normalise_rot((T @ v).reshape(3, 3).T)
    tY, tZ = _rw_translation(RA, tA, RB, tB, RY, RZ)
    # The top eigenvector is determined to ~eps K^2 / gap: the gap must exceed sqrt(eps) K^2
    # (a repeated top singular value, e.g. at 180-degree motion sets, has none).
    ok = K**2 - w[-2] > _eps(RA.dtype) ** 0.5 * K**2
    return RY, tY, RZ, tZ, ok


def _li(RA, tA, RB, tB):
    # Row-major vec. R_A R_Y - R_Z R_B = 0 and R_A t_Y - t_Z - R_Z t_B = -t_A.
    dt = RA.dtype
    K = RA.shape[0]
    eye3 = jnp.eye(3, dtype=dt)
    k1 = jnp.einsum("kac,bd->kabcd", RA, eye3).reshape(K, 9, 9)  # kron(R_A, I)
    k2 = jnp.einsum("ac,kdb->kabcd", eye3, RB).reshape(K, 9, 9)  # kron(I, R_B^T)
    kt = jnp.einsum("ac,kd->kacd", eye3, tB).reshape(K, 3, 9)  # kron(I, t_B^T)
    top = jnp.concatenate([k1, -k2, jnp.zeros((K, 9, 6), dt)], axis=-1)
    bot = jnp.concatenate(
        [jnp.zeros((K, 3, 9), dt), -kt, RA, -jnp.broadcast_to(eye3, RA.shape)], axis=-1
    )
    A = jnp.concatenate([top, bot], axis=-2).reshape(K * 12, 24)
    rhs = jnp.concatenate([jnp.zeros((K, 9), dt), -tA], axis=-1).reshape(K * 12)
    x = jnp.linalg.solve(A.T @ A + 1e-300 * jnp.eye(24, dtype=dt), A.T @ rhs)
    RY = _normalise_rot(x[:9].reshape(3, 3))
    RZ = _normalise_rot(x[9:18].reshape(3, 3))
    return RY, x[18:21], RZ, x[21:24]


# --------------------------------------------------------------------------- #
# Single-problem drivers.
# --------------------------------------------------------------------------- #


def _predicted_error(method, s1, L, eps):
    """The predicted rounding error of ``method``'s answer (rad and m) for motions of
    spread ``s1`` (rad) and translation scale ``L`` (m), in precision ``eps``."""
    c = COND_LIMITS[method][0 if eps >= _eps(np.float32) else 1]
    s1 = jnp.maximum(s1, jnp.finfo(s1.dtype).tiny)
    return c * eps * ((1.0 + L) / s1) ** 3


def _angle_keep(vA, vB, pair_angles):
    """Pairs whose hand and marker motions both turn by an angle within ``pair_angles``
    (lo, hi) rad, read off |v| = 2 sin(angle / 2) (Tsai's |P|, as OpenCV reads it)."""
    lo, hi = (2.0 * np.sin(a / 2.0) for a in pair_angles)
    nA, nB = jnp.linalg.norm(vA, axis=-1), jnp.linalg.norm(vB, axis=-1)
    return (nA >= lo) & (nB >= lo) & (nA <= hi) & (nB <= hi)


def _conditioning(T_R_E, T_C_M, method, pair_angles=None):
    """(w, ok, predicted error): the pair weights (0 for a pair left out) and the flag of
    the motion set's conditioning for ``method`` (see the module docstring)."""
    dt = T_R_E.dtype
    eps = _eps(dt)
    wA, vA = _pair_quat(T_R_E[:, :3, :3])
    wB, vB = _pair_quat(_after(T_C_M[:, :3, :3], wA))
    if method in _PAIR_SIGN:
        keep = (jnp.abs(wA) > eps**0.5) & (jnp.abs(wB) > eps**0.5)
    else:
        keep = None
    if pair_angles is not None:
        sel = _angle_keep(vA, vB, pair_angles)
        keep = sel if keep is None else keep & sel
    sA = _spread(vA, keep)
    sB = _spread(_after(vB, sA), keep)
    s1 = jnp.minimum(sA[0], sB[0])
    t = jnp.concatenate([T_R_E[:, :3, 3], T_C_M[:, :3, 3]])
    L = jnp.max(jnp.abs(t))
    err = _predicted_error(method, s1, L, eps)
    ok = (err <= eps**0.5) & jnp.isfinite(err)
    w = jnp.ones_like(wA) if keep is None else keep.astype(dt)
    return _after(w, sB), ok, err


def _hand_eye_single(T_R_E, T_C_M, method, raw=False, pair_angles=None):
    """One problem: (T_C_R, T_E_M, valid), or with ``raw`` the unmasked answer, the flag
    and the predicted error (for benchmarks/hand_eye_conditioning.py). ``pair_angles``
    (lo, hi) rad: only the pairs within it enter the solve (rotation and translation)."""
    dt = T_R_E.dtype
    K = T_R_E.shape[0]
    eye = jnp.eye(4, dtype=dt)
    if K < 3:
        return eye, eye, jnp.array(False)
    ok_in = _rigid(T_R_E) & _rigid(T_C_M)
    T_R_E, T_C_M = _sanitize_T(T_R_E), _sanitize_T(T_C_M)
    w, ok, err = _conditioning(T_R_E, T_C_M, method, pair_angles)
    ok = ok & ok_in
    T_R_E, T_C_M = _after((T_R_E, T_C_M), ok)
    if method in _AXXB:
        RA, tA = _rel(T_R_E)
        RB, tB = _rel(T_C_M)
        # The selected pairs also weigh the translation; without a selection it reads
        # every pair, as before (bit for bit).
        wt = None if pair_angles is None else w
        if method in _QUAT_SIGN:
            sb = _pair_signs(RA, tA, RB, tB)
            RX, tX, ok_m = _AXXB[method](RA, tA, RB, tB, w, sb, wt=wt)
        else:
            RX, tX, ok_m = _AXXB[method](RA, tA, RB, tB, w, wt=wt)
        T_R_C = se3.make_unchecked(RX, tX)
        T_C_R = se3.inverse_unchecked(T_R_C)
        T_E_M = _chordal_mean(_rigid_mm(_rigid_mm(se3.inverse_unchecked(T_R_E), T_R_C), T_C_M))
    else:
        args = (T_C_M[:, :3, :3], T_C_M[:, :3, 3], T_R_E[:, :3, :3], T_R_E[:, :3, 3])
        if method == "shah":
            RY, tY, RZ, tZ, ok_m = _shah(*args)
        else:
            RY, tY, RZ, tZ = _li(*args)
            ok_m = jnp.array(True)
        T_C_R = se3.make_unchecked(RZ, tZ)
        T_E_M = se3.inverse_unchecked(se3.make_unchecked(RY, tY))
    ok = ok & ok_m & jnp.all(finite_p(T_C_R)) & jnp.all(finite_p(T_E_M))
    if raw:
        return T_C_R, T_E_M, ok, err
    return jnp.where(ok, T_C_R, eye), jnp.where(ok, T_E_M, eye), ok


@functools.partial(jax.jit, static_argnames=("method", "pair_angles"))
def hand_eye_unchecked(T_R_E, T_C_M, method="tsai", pair_angles=None):
    """Batched hand-eye without input checks: (T_C_R, T_E_M, valid)."""
    f = functools.partial(_hand_eye_single, method=method, pair_angles=pair_angles)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4)->(4,4),(4,4),()")(T_R_E, T_C_M)


@functools.partial(jax.jit, static_argnames=("method", "pair_angles"))
def hand_eye_raw(T_R_E, T_C_M, method="tsai", pair_angles=None):
    """``hand_eye_unchecked`` without the placeholders: (T_C_R, T_E_M, valid, predicted error)."""
    f = functools.partial(_hand_eye_single, method=method, raw=True, pair_angles=pair_angles)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4)->(4,4),(4,4),(),()")(T_R_E, T_C_M)


def _pose_residual(T_C_R, T_R_E, T_E_M, T_C_M, scale):
    P = T_C_R @ T_R_E @ T_E_M
    r_rot = (P[:, :3, :3] - T_C_M[:, :3, :3]).reshape(-1) * scale
    r_t = (P[:, :3, 3] - T_C_M[:, :3, 3]).reshape(-1)
    return jnp.concatenate([r_rot, r_t])


def _refine_single(T_R_E, T_C_M, T_C_R, T_E_M, iters, scale):
    dt = T_R_E.dtype
    eye = jnp.eye(4, dtype=dt)
    ok_in = _rigid(T_R_E) & _rigid(T_C_M) & _rigid(T_C_R) & _rigid(T_E_M)
    T_R_E, T_C_M = _sanitize_T(T_R_E), _sanitize_T(T_C_M)
    T_C_R0, T_E_M0 = _sanitize_T(T_C_R), _sanitize_T(T_E_M)

    def compose(x, Z, X):
        dZ = se3.make_unchecked(se3.exp_so3_unchecked(x[:3]), x[3:6])
        dX = se3.make_unchecked(se3.exp_so3_unchecked(x[6:9]), x[9:12])
        return dZ @ Z, X @ dX

    def res(x, Z, X):
        Zn, Xn = compose(x, Z, X)
        return _pose_residual(Zn, T_R_E, Xn, T_C_M, scale)

    def step(_, state):
        Z, X, lam = state
        x0 = jnp.zeros(12, dt)
        r = res(x0, Z, X)
        J = jax.jacfwd(res)(x0, Z, X)
        H = J.T @ J
        g = J.T @ r
        dx = -jnp.linalg.solve(H + lam * jnp.diag(jnp.diag(H) + 1e-12), g)
        Zn, Xn = compose(dx, Z, X)
        better = jnp.sum(res(dx, Z, X) ** 2) < jnp.sum(r**2)
        better = better & jnp.all(jnp.isfinite(dx))
        Z = jnp.where(better, Zn, Z)
        X = jnp.where(better, Xn, X)
        lam = jnp.clip(jnp.where(better, lam * 0.3, lam * 10.0), 1e-12, 1e12)
        return Z, X, lam

    Z, X, _ = jax.lax.fori_loop(0, iters, step, (T_C_R0, T_E_M0, jnp.asarray(1e-3, dt)))
    Z = se3.make_unchecked(se3.project_to_so3_unchecked(Z[:3, :3]), Z[:3, 3])
    X = se3.make_unchecked(se3.project_to_so3_unchecked(X[:3, :3]), X[:3, 3])
    ok = ok_in & jnp.all(jnp.isfinite(Z)) & jnp.all(jnp.isfinite(X))
    return jnp.where(ok, Z, eye), jnp.where(ok, X, eye), ok


@functools.partial(jax.jit, static_argnames=("iters",))
def refine_unchecked(T_R_E, T_C_M, T_C_R, T_E_M, *, iters=10, scale=1.0):
    f = functools.partial(_refine_single, iters=iters, scale=scale)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4),(4,4),(4,4)->(4,4),(4,4),()")(
        T_R_E, T_C_M, T_C_R, T_E_M
    )


def _multi_single(T_C_E, T_R_E, P, w, method):
    dt = T_C_E.dtype
    eye = jnp.eye(4, dtype=dt)
    K = T_C_E.shape[0]
    ok_in = _rigid(T_C_E) & _rigid(T_R_E) & jnp.all(jnp.isfinite(P)) & jnp.all(jnp.isfinite(w))
    T_C_E, T_R_E = _sanitize_T(T_C_E), _sanitize_T(T_R_E)
    P = jnp.where(jnp.isfinite(P), P, 0.0)
    w = jnp.where(jnp.isfinite(w) & (w > 0), w, 0.0)
    if method == "points":
        Q_C = se3.transform_points_unchecked(T_C_E, P[None])  # (K, M, 3)
        P_R = se3.transform_points_unchecked(T_R_E, P[None])
        T, ok = register_single(P_R.reshape(-1, 3), Q_C.reshape(-1, 3), w.reshape(-1))
    else:
        wk = jnp.mean(w, axis=-1)
        ok = jnp.sum(wk) > 0
        wk = jnp.where(ok, wk, jnp.ones_like(wk))
        T = _chordal_mean(T_C_E @ se3.inverse_unchecked(T_R_E), wk)
    ok = ok & ok_in & (K >= 1) & jnp.all(jnp.isfinite(T))
    return jnp.where(ok, T, eye), ok


@functools.partial(jax.jit, static_argnames=("method",))
def calibrate_multi_unchecked(T_C_E, T_R_E, points_E, weights, method="points"):
    f = functools.partial(_multi_single, method=method)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4),(m,3),(k,m)->(4,4),()")(
        T_C_E, T_R_E, points_E, weights
    )


# --------------------------------------------------------------------------- #
# Public API.
# --------------------------------------------------------------------------- #


def _poses(name, T, K=None, min_k=1):
    T = se3.as_float(check_transform(name, T))
    if T.ndim < 3:
        raise ValueError(f"{name}: expected shape (..., K, 4, 4), got {tuple(T.shape)}")
    if K is not None and T.shape[-3] != K:
        raise ValueError(f"{name}: expected K={K} poses to match, got shape {tuple(T.shape)}")
    if T.shape[-3] < min_k:
        raise ValueError(f"{name}: need at least {min_k} poses, got {T.shape[-3]}")
    return T


def _common(*xs):
    dtype = jnp.result_type(*xs)
    return tuple(jnp.asarray(x, dtype) for x in xs)


def calibrate_multi(T_C_E, T_R_E, points_E=None, weights=None, *, method="points"):
    """One ``T_C_R`` from K simultaneous estimates. Returns ``(T_C_R (..., 4, 4), valid)``.

    ``T_C_E`` (..., K, 4, 4) end-effector poses in the camera (estimated), ``T_R_E``
    (..., K, 4, 4) forward kinematics, ``points_E`` (..., M, 3) model points on the
    end-effector, ``weights`` (..., K, M) optional (0 ignores a point; default ones).

    * ``"points"``: weighted Kabsch registration of the K*M pairs ``T_R_E_k p_i`` (in R)
      -> ``T_C_E_k p_i`` (in C), i.e. ``argmin sum w_ki ||T_C_R T_R_E_k p_i - T_C_E_k p_i||^2``.
      Needs non-collinear points overall (see ``solvers.register``).
    * ``"chordal"``: chordal L2 mean of ``T_C_R_k = T_C_E_k inv(T_R_E_k)``: SVD projection of
      the (weighted) sum of rotations, (weighted) mean of translations; pose weight
      ``mean_i w_ki``. ``points_E`` is not needed.

    ``valid`` is False (identity placeholder) where a pose fails ``_checks.transform_p``,
    ``points_E`` or ``weights`` are not finite, all weights are 0, the points are degenerate
    (``"points"``) or the result is not finite; eagerly, bad input raises ``ValueError``.
    """
    if method not in _MULTI_METHODS:
        raise ValueError(f"method: expected one of {_MULTI_METHODS}, got {method!r}")
    T_C_E = _poses("T_C_E", T_C_E)
    K = T_C_E.shape[-3]
    T_R_E = _poses("T_R_E", T_R_E, K)
    if points_E is None:
        if method == "points":
            raise ValueError("points_E: required for method='points'")
        points_E = jnp.zeros((1, 3), T_C_E.dtype)
    points_E = se3.as_float(check_shape("points_E", points_E, (None, 3)))
    check_finite("points_E", points_E)
    M = points_E.shape[-2]
    if method == "points" and M < 1:
        raise ValueError("points_E: need at least one point")
    if weights is None:
        weights = jnp.ones((K, M), T_C_E.dtype)
    else:
        weights = se3.as_float(check_shape("weights", weights, (None, None)))
        if weights.shape[-2:] not in ((K, M), (1, M), (K, 1), (1, 1)):
            raise ValueError(f"weights: expected shape (..., {K}, {M}), got {weights.shape}")
        check_finite("weights", weights)
        a = concrete_numpy(weights)
        if a is not None and np.any(a < 0):
            raise ValueError("weights: must be >= 0")
        weights = jnp.broadcast_to(weights, weights.shape[:-2] + (K, M))
    T_C_E, T_R_E, points_E, weights = _common(T_C_E, T_R_E, points_E, weights)
    return calibrate_multi_unchecked(T_C_E, T_R_E, points_E, weights, method=method)


def _check_pair_angles(pair_angles, method):
    """``pair_angles`` as a static (lo, hi) tuple of floats, or ``ValueError``."""
    if pair_angles is None:
        return None
    if method not in _AXXB:
        raise ValueError(
            f"pair_angles: selects pose pairs of the AX=XB methods {tuple(_AXXB)}; "
            f"{method!r} solves on the poses themselves"
        )
    try:
        lo, hi = (float(a) for a in pair_angles)
    except jax.errors.ConcretizationTypeError:
        raise ValueError(
            "pair_angles: must be concrete numbers (static under jax.jit: pass them from "
            "outside the traced function), got traced values"
        ) from None
    except (TypeError, ValueError):
        raise ValueError(
            f"pair_angles: expected (min, max) angles in radians, got {pair_angles!r}"
        ) from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo < hi <= np.pi):
        raise ValueError(
            f"pair_angles: expected 0 <= min < max <= pi (radians), got ({lo!r}, {hi!r})"
        )
    return lo, hi


def hand_eye(T_R_E, T_C_M, method="tsai", *, pair_angles=None):
    """Eye-to-hand calibration with a marker on the hand: ``(T_C_R, T_E_M, valid)``.

    ``T_R_E`` (..., K, 4, 4) forward kinematics, ``T_C_M`` (..., K, 4, 4) marker poses in
    the camera, K >= 3; batch dims broadcast. ``method`` one of ``HAND_EYE_METHODS``:

    * AX = XB on all K(K-1)/2 pose pairs (see module docstring for A, B, X = T_R_C):
      ``tsai`` (Tsai-Lenz 1989, modified Rodrigues vectors), ``park`` (Park-Martin 1994,
      log map + polar decomposition), ``horaud`` (Horaud-Dornaika 1995, quaternion
      eigenvector), ``daniilidis`` (1999, dual-quaternion null space), ``andreff`` (2001,
      linear Kronecker system, rotation and translation jointly). Rotation-then-
      translation methods solve ``(R_A - I) t_X = R_X t_B - t_A`` by least squares.
    * Robot-world A_k Y = Z B_k on the K poses, both unknowns at once: ``shah`` (2013,
      Kronecker SVD then translation least squares) and ``li`` (2010, one linear system
      in both rotations and translations, rotations re-orthonormalised).

    ``valid`` is False (identity placeholders) where an input pose fails
    ``_checks.transform_p`` (non-finite, not rigid within the dtype's tolerance, last row not
    (0, 0, 0, 1)), K < 3, the motion set is too ill-conditioned for ``method`` in the
    input's precision (module docstring: fewer than two rotation axes, motions too small,
    180-degree pairs for the sign-reading methods, R_X near 180 degrees for tsai), or the
    result is not finite. On noise-free data a valid answer is right to ~sqrt(eps) (rad, m).

    ``pair_angles`` (min, max) in radians, for the AX = XB methods: only the pose pairs
    whose hand and marker motions both turn by an angle within it enter the solve, for the
    rotation and the translation alike, and the conditioning test runs on them (a set
    left with too few is not valid). ``None`` (default) uses every pair.
    ``OPENCV_TSAI_PAIR_ANGLES`` (17.25 to 116.42 degrees) is the selection OpenCV's Tsai
    makes (``cv2.calibrateHandEye`` since 4.10); with it ``method="tsai"`` gives OpenCV's
    answer (to 1e-12 m in float64 on ``tests/test_recorded.py``'s recording). Every pair
    is the default because dropping the wide motions costs accuracy where a recording has
    them: on the wide recordings of ``examples/hand_eye_vs_opencv.py`` the selection puts
    the camera 0.749 mm from the truth on average against 0.542 mm with every pair, and
    on its robot-cell recordings the two are the same, 0.908 mm (docs/handeye.md).

    Example::

        T_C_R, T_E_M, ok = hand_eye(T_R_E, T_C_M, "tsai", pair_angles=OPENCV_TSAI_PAIR_ANGLES)
    """
    if method not in HAND_EYE_METHODS:
        raise ValueError(f"method: expected one of {HAND_EYE_METHODS}, got {method!r}")
    pair_angles = _check_pair_angles(pair_angles, method)
    T_R_E = _poses("T_R_E", T_R_E, min_k=3)
    T_C_M = _poses("T_C_M", T_C_M, T_R_E.shape[-3])
    T_R_E, T_C_M = _common(T_R_E, T_C_M)
    return hand_eye_unchecked(T_R_E, T_C_M, method=method, pair_angles=pair_angles)


def refine(T_R_E, T_C_M, T_C_R, T_E_M, *, iters: int = 10, rot_scale: float = 1.0):
    """Levenberg-Marquardt refinement of both unknowns: ``(T_C_R, T_E_M, valid)``.

    Minimises ``sum_k rot_scale^2 ||R_pred_k - R_C_M_k||_F^2 + ||t_pred_k - t_C_M_k||^2``
    with ``T_pred_k = T_C_R @ T_R_E_k @ T_E_M``, over 12 parameters (left se(3) increment
    on ``T_C_R``, right increment on ``T_E_M``), ``iters`` damped Gauss-Newton steps
    (a step is kept only if it lowers the cost). ``rot_scale`` (metres, finite, > 0) and
    ``iters`` (int >= 0) are static; a bad value raises ``ValueError`` naming it.

    ``valid`` is False (identity placeholders) where any input pose fails
    ``_checks.transform_p`` (non-finite, not rigid, last row not (0, 0, 0, 1)) or the result
    is not finite. It says nothing about convergence: check the residual for that.
    """
    iters = check_int("iters", iters, minimum=0)
    rot_scale = check_real("rot_scale", rot_scale, positive=True)
    T_R_E = _poses("T_R_E", T_R_E, min_k=1)
    T_C_M = _poses("T_C_M", T_C_M, T_R_E.shape[-3])
    T_C_R = se3.as_float(check_transform("T_C_R", T_C_R))
    T_E_M = se3.as_float(check_transform("T_E_M", T_E_M))
    T_R_E, T_C_M, T_C_R, T_E_M = _common(T_R_E, T_C_M, T_C_R, T_E_M)
    return refine_unchecked(T_R_E, T_C_M, T_C_R, T_E_M, iters=int(iters), scale=float(rot_scale))
