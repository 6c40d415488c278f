"""Pinhole projection with the scene's intrinsics (OpenCV convention, no distortion)."""

from __future__ import annotations

import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_shape

__all__ = ["project", "in_image"]

_MIN_DEPTH = 1e-6


def project_unchecked(K, T_C_X, points_X):
    """Pixels (..., N, 2) and depths (..., N) of points given in frame X."""
    p_C = se3.transform_points_unchecked(T_C_X, points_X)
    z = p_C[..., 2]
    zs = jnp.where(z > _MIN_DEPTH, z, _MIN_DEPTH)
    uv = jnp.einsum("ij,...nj->...ni", K[:2, :2], p_C[..., :2] / zs[..., None]) + K[:2, 2]
    return uv, z


def project(K, T_C_X, points_X):
    """Project points ``points_X`` (..., N, 3) of frame X through camera pose ``T_C_X``.

    ``u = fx x/z + cx``, ``v = fy y/z + cy`` in the optical frame C (z forward). Returns
    ``(uv, depth)``; points at or behind the camera get a finite placeholder pixel and
    depth <= 0, so callers can flag them.
    """
    K = check_shape("K", K, (3, 3))
    T_C_X = check_shape("T_C_X", T_C_X, (4, 4))
    points_X = check_shape("points_X", points_X, (None, 3))
    return project_unchecked(K, T_C_X, points_X)


def in_image(uv, depth, image_size, margin_px: float = 0.0):
    """(..., N) bool: in front of the camera and inside the image, ``margin_px`` from edges."""
    W, H = image_size
    u, v = uv[..., 0], uv[..., 1]
    return (
        (depth > _MIN_DEPTH)
        & (u >= margin_px)
        & (u <= W - 1 - margin_px)
        & (v >= margin_px)
        & (v <= H - 1 - margin_px)
    )
