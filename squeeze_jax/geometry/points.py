"""Weighted point sets and the pinhole for the pose solvers (one problem, no batch dims).

Sanitising (non-finite values, weights, intrinsics), weighted centroids, the collinearity
test, normalised image coordinates, the reprojection, and the finite placeholder pose that
the solvers return where ``valid`` is False. Conventions as in ``squeeze_jax.geometry``.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

from squeeze_jax.core import se3

__all__ = [
    "MIN_DEPTH",
    "all_finite",
    "normalize_pixels",
    "park_unused",
    "placeholder",
    "reproject",
    "sanitize",
    "sanitize_K",
    "sanitize_weights",
    "spread_ok",
    "wmean",
]

MIN_DEPTH = 1e-6  # metres; same clamp as ``camera.project_unchecked``
# Point sets whose second singular value (of the centred, weighted coordinates) is below
# this fraction of the first are treated as collinear (or coincident).
_COLLINEAR_TOL = 1e-3


def placeholder(dtype):
    return se3.make_unchecked(jnp.eye(3, dtype=dtype), jnp.array([0.0, 0.0, 1.0], dtype=dtype))


def all_finite(*xs):
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(x)) for x in xs])


def sanitize(x, fill=0.0):
    return jnp.where(jnp.isfinite(x), x, fill)


def sanitize_K(K):
    """(K, ok): K if finite with an invertible focal block, else the identity."""
    ok = all_finite(K) & (jnp.abs(K[0, 0] * K[1, 1] - K[0, 1] * K[1, 0]) > 0)
    return jnp.where(ok, K, jnp.eye(3, dtype=K.dtype)), ok


def normalize_pixels(K, uv):
    """Pixels (N, 2) -> normalised image coordinates K2^-1 (uv - c) (N, 2)."""
    a, b, c, d = K[0, 0], K[0, 1], K[1, 0], K[1, 1]
    du = uv[:, 0] - K[0, 2]
    dv = uv[:, 1] - K[1, 2]
    det = a * d - b * c
    return jnp.stack([(d * du - b * dv) / det, (a * dv - c * du) / det], axis=-1)


def sanitize_weights(w):
    """Sanitised weights and a safe version (all ones when every weight is zero)."""
    w = jnp.where(jnp.isfinite(w) & (w > 0), w, 0.0)
    ws = jnp.where(jnp.sum(w) > 0, w, jnp.ones_like(w))
    return w, ws


def wmean(x, w):
    return (w @ x) / jnp.sum(w)


def park_unused(x, w):
    """Move zero-weight points onto the weighted centroid so that arbitrary (finite)
    values there cannot overflow the projection (0 * inf = NaN)."""
    return jnp.where((w > 0)[:, None], x, wmean(x, w))


def spread_ok(x, w):
    """False if the weighted points x (N, d) are collinear or coincident."""
    y = jnp.sqrt(w)[:, None] * (x - wmean(x, w))
    n, d = y.shape
    if n < d:  # static: pad so there are at least two singular values
        y = jnp.concatenate([y, jnp.zeros((d - n, d), y.dtype)], axis=0)
    s = jnp.linalg.svd(y, compute_uv=False)
    return (s[0] > 0) & (s[1] > _COLLINEAR_TOL * s[0])


def reproject(K, R, t, P):
    """Pixels (N, 2), clamped depths (N,), raw depths (N,), normalised xy (N, 2)."""
    pc = P @ R.T + t
    z = pc[:, 2]
    zs = jnp.where(z > MIN_DEPTH, z, MIN_DEPTH)
    xn = pc[:, :2] / zs[:, None]
    return xn @ K[:2, :2].T + K[:2, 2], zs, z, xn
