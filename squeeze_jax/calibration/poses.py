"""Pose sets for the multi-pose solvers: rigidity flags, sanitising, pair motions, rigid
products, the chordal mean, and the check of a (..., K, 4, 4) input at the Python boundary.

One problem (no batch dims) unless said; for jitted code under ``jnp.vectorize``.
"""

from __future__ import annotations

import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_transform, transform_p

__all__ = [
    "all_rigid",
    "chordal_mean",
    "check_poses",
    "pair_motions",
    "rigid_mm",
    "sanitize_poses",
]


def _mT(x):
    return jnp.swapaxes(x, -1, -2)


def all_rigid(T):
    """``checks.transform_p`` of every pose in ``T`` (..., 4, 4), ANDed to one flag."""
    return jnp.all(transform_p(T))


def sanitize_poses(T):
    """``T`` with every non-finite pose replaced by the identity (keeps the solvers NaN-free).

    Finite but non-rigid poses pass through: ``all_rigid`` flags them and the placeholders mask
    the answer. (Sanitising by ``transform_p`` changes XLA's fusion of shah's float32 program
    and its answers by ~30 ulp; this keeps the shipped reports bit for bit.)"""
    ok = jnp.isfinite(T).all(axis=(-1, -2), keepdims=True)
    return jnp.where(ok, T, jnp.eye(4, dtype=T.dtype))


def pair_motions(T):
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


def rigid_mm(T, U):
    """T @ U for rigid 4x4 transforms via their 3x3 blocks (see ``pair_motions``)."""
    R = T[..., :3, :3] @ U[..., :3, :3]
    t = jnp.sum(T[..., :3, :3] * U[..., None, :3, 3], axis=-1) + T[..., :3, 3]
    return se3.make_unchecked(R, t)


def chordal_mean(T, w=None):
    """Chordal L2 mean (SVD projection of the weighted rotation sum, mean translation)."""
    if w is None:
        w = jnp.ones(T.shape[:-2], T.dtype)
    w = w / jnp.sum(w)
    R = se3.project_to_so3_unchecked(jnp.einsum("k,kab->ab", w, T[:, :3, :3]))
    t = jnp.einsum("k,ka->a", w, T[:, :3, 3])
    return se3.make_unchecked(R, t)


def check_poses(name, T, K=None, min_k=1):
    T = se3.as_float(check_transform(name, T))
    if T.ndim < 3:
        raise ValueError(f"{name}: expected shape (..., K, 4, 4), got {tuple(T.shape)}")
    if K is not None and T.shape[-3] != K:
        raise ValueError(f"{name}: expected K={K} poses to match, got shape {tuple(T.shape)}")
    if T.shape[-3] < min_k:
        raise ValueError(f"{name}: need at least {min_k} poses, got {T.shape[-3]}")
    return T
