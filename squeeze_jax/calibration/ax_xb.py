"""The AX = XB hand-eye solvers: tsai, park, horaud, daniilidis, andreff.

Mapping to the classic ``A X = X B`` (used by tsai, park, horaud, daniilidis, andreff):
unknown ``X = T_R_C = inv(T_C_R)``, and ``T_E_R_k @ X @ T_C_M_k = T_E_M`` is constant, so
for every pair ``i < j`` (all K(K-1)/2 pairs, as OpenCV does)::

    A_ij = T_R_E_j @ inv(T_R_E_i)      (hand motion, seen in the base)
    B_ij = T_C_M_j @ inv(T_C_M_i)      (marker motion, seen in the camera)
    A_ij @ X = X @ B_ij

This is exactly OpenCV's eye-in-hand system with ``gripper2base = inv(T_R_E_k)`` and
``target2cam = T_C_M_k``: ``cv2.calibrateHandEye`` then returns "cam2gripper" = ``T_R_C``.

Quaternion signs are canonicalised (w >= 0) so sign flips of the input do not matter.
Tsai, Horaud and Daniilidis then read each pair's marker-motion sign against a first,
sign-free estimate of R_X (andreff), so noise cannot flip one pair near 180 degrees
against the rest (``pair_signs``; ``tests/calibration/test_hand_eye.py`` has the recordings where
that put an answer flagged valid 35-39 mm off).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.linalg import eigh2, gram, solve3, solve3_cond

__all__ = ["AXXB_SOLVERS", "QUAT_SIGN_METHODS", "pair_signs"]

_TSAI_COND = 1e-2  # eps * cond(N) above which Tsai's normal matrix is singular (R_X ~ 180 deg)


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


def _translation_ls(RA, tA, tB, RX, wt=None):
    """t_X minimising sum ||(R_A - I) t_X - (R_X t_B - t_A)||^2 (pair weights ``wt``)."""
    C = RA - jnp.eye(3, dtype=RA.dtype)
    d = tB @ RX.T - tA
    if wt is not None:
        C, d = C * wt[:, None, None], d * wt[:, None]
    N, b = gram(C, d)
    return solve3(N, b)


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
# out (near 180 degrees, see ``motion_conditioning``). Multiplying by 1.0 is exact, so a set without
# such pairs gives bit for bit the unweighted answer. Every solver returns (R_X, t_X, ok)
# with ``ok`` its own conditioning test (True where it has none).


def _tsai(RA, tA, RB, tB, w, sb=None, wt=None):
    qa, qb = se3.matrix_to_quat_unchecked(RA), se3.matrix_to_quat_unchecked(RB)
    qb = qb if sb is None else qb * sb[:, None]
    Pg, Pc = 2 * qa[:, 1:], 2 * qb[:, 1:]
    w = w[:, None]  # weighting the vectors (not the 3x3 blocks) is cheaper and as exact
    S = se3.hat((Pg + Pc) * w)
    d = (Pc - Pg) * w
    N, b = gram(S, d)
    Pp, cond = solve3_cond(N, b)
    P = 2 * Pp / jnp.sqrt(1 + jnp.sum(Pp * Pp))
    RX = _rot_from_mrp2(P)
    # Tsai's own singularity: at R_X = 180 deg every Pg + Pc is parallel to its axis and N
    # is singular (the modified Rodrigues vector Pp = tan(θ/2) axis is infinite).
    ok = se3.eps(RA) * cond <= _TSAI_COND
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
    S = gram(D)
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
    G = gram(jnp.concatenate([D, Dd], axis=-1))
    A, B, C = G[:4, :4], G[:4, 4:], G[4:, 4:]  # D^T D, D^T Dd, Dd^T Dd
    S = jnp.block([[A + C, B.T], [B, A]])
    _, V = jnp.linalg.eigh(S)
    v1, v2 = V[:, 0], V[:, 1]
    u = jnp.stack([v1[:4], v2[:4]])  # real parts
    w = jnp.stack([v1[4:], v2[4:]])  # dual parts
    Q = 0.5 * (u @ w.T + w @ u.T)  # lambda^T Q lambda = q . q'
    U = u @ u.T  # lambda^T U lambda = |q|^2
    mu, E = eigh2(Q)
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


AXXB_SOLVERS = {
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
QUAT_SIGN_METHODS = ("tsai", "horaud", "daniilidis")


def pair_signs(RA, tA, RB, tB):
    """(P,) +-1: the sign that makes each pair's q_B consistent with its q_A."""
    RX0 = _andreff(RA, tA, RB, tB)[0]
    qa, qb = se3.matrix_to_quat_unchecked(RA), se3.matrix_to_quat_unchecked(RB)
    dot = jnp.einsum("pa,ab,pb->p", qa[:, 1:], RX0, qb[:, 1:])
    wide = jnp.minimum(jnp.abs(qa[:, 0]), jnp.abs(qb[:, 0])) < np.sqrt(0.5)
    return jnp.where(wide & (dot < 0), -1.0, 1.0).astype(RA.dtype)
