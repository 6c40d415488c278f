"""The robot-world hand-eye solvers A_k Y = Z B_k: shah and li.

Robot-world methods (shah, li) solve ``A_k Y = Z B_k`` for both unknowns at once with
``A_k = T_C_M_k``, ``B_k = T_R_E_k``, ``Y = T_M_E``, ``Z = T_C_R``. In OpenCV terms
(``cv2.calibrateRobotWorldHandEye``): ``world2cam = T_C_M_k``, ``base2gripper = T_R_E_k``;
it returns ``base2world = T_M_E`` (so ``T_E_M`` is its inverse) and ``gripper2cam = T_C_R``.
"""

from __future__ import annotations

import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.linalg import solve3

__all__ = ["li", "shah"]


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
    tY = solve3(S, b - M.T @ D / K)
    return tY, (M @ tY - D) / K


def shah(RA, tA, RB, tB):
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
    ok = K**2 - w[-2] > se3.eps(RA) ** 0.5 * K**2
    return RY, tY, RZ, tZ, ok


def li(RA, tA, RB, tB):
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
