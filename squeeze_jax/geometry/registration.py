"""Weighted rigid registration of 3D point sets (Kabsch 1976; Umeyama 1991 without scale)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.linalg import as_common_dtype
from squeeze_jax.geometry.inputs import check_array, check_n, check_weights
from squeeze_jax.geometry.points import (
    all_finite,
    park_unused,
    placeholder,
    sanitize,
    sanitize_weights,
    spread_ok,
    wmean,
)

__all__ = ["register", "register_single", "register_unchecked"]


def _kabsch(P, Q, w):
    """R, t minimising sum_i w_i ||R p_i + t - q_i||^2 (det-corrected SVD)."""
    pm, qm = wmean(P, w), wmean(Q, w)
    H = ((P - pm) * w[:, None]).T @ (Q - qm)  # sum w p q^T
    U, _, Vt = jnp.linalg.svd(H)
    d = jnp.sign(se3.det3(Vt.T @ U.T))
    d = jnp.where(d == 0, 1.0, d)
    D = jnp.diag(jnp.stack([jnp.ones_like(d), jnp.ones_like(d), d]))
    R = Vt.T @ D @ U.T
    return R, qm - R @ pm


def register_single(P, Q, w):
    dtype = P.dtype
    finite = all_finite(P, Q, w) & jnp.all(w >= 0)
    P, Q = sanitize(P), sanitize(Q)
    w, ws = sanitize_weights(w)
    P, Q = park_unused(P, ws), park_unused(Q, ws)
    enough = jnp.sum(w > 0) >= 3
    spread = spread_ok(P, ws) & spread_ok(Q, ws)
    R, t = _kabsch(P, Q, ws)
    T = se3.make_unchecked(R, t)
    valid = finite & enough & spread & all_finite(T)
    return jnp.where(valid, T, placeholder(dtype)), valid


@jax.jit
def register_unchecked(P, Q, weights):
    """Batched weighted rigid registration without input checks: (T_Q_P, valid)."""
    return jnp.vectorize(register_single, signature="(n,3),(n,3),(n)->(4,4),()")(P, Q, weights)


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
    P = check_array("P", P, (None, 3))
    Q = check_array("Q", Q, (None, 3))
    n = P.shape[-2]
    check_n("Q", Q, n, -2)
    weights = check_weights(weights, n, P.dtype)
    P, Q, weights = as_common_dtype(P, Q, weights)
    return register_unchecked(P, Q, weights)
