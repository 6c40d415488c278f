"""OpenCV's camera model in JAX: ``cv2.projectPoints`` with its distortion terms.

The model (OpenCV, "Camera Calibration and 3D Reconstruction", the ``calib3d`` module's
camera model): a point ``p_C = R p_M + t`` of the camera's optical frame C (z forward,
x right, y down) goes to

    x' = X / Z,  y' = Y / Z,  r^2 = x'^2 + y'^2
    x'' = x' (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
          + 2 p1 x'y' + p2 (r^2 + 2 x'^2) + s1 r^2 + s2 r^4
    y'' = y' (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
          + p1 (r^2 + 2 y'^2) + 2 p2 x'y' + s3 r^2 + s4 r^4
    u = fx x'' + cx,  v = fy y'' + cy

with the distortion vector ``dist`` = (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3,
s4[, tau_x, tau_y]]]]) of length 0, 4, 5, 8, 12 or 14, missing terms zero. The tilted
sensor terms (tau_x, tau_y) are accepted only when both are zero (the model is then the
same); ``project_points`` refuses a tilted sensor. As in OpenCV, only fx, fy, cx, cy of
``K`` are read (``project_points`` refuses a non-zero skew), and a point at ``Z = 0``
uses ``1 / Z = 1`` (OpenCV's ``z ? 1/z : 1``); points behind the camera are projected
too, and the returned depth ``Z`` lets callers flag them.

``project_points_unchecked`` pads ``dist`` to 12 terms before it reaches the jitted
program, so one compiled program serves every length; it is meant for other library
modules' jitted code. ``project_points`` checks its inputs at the Python boundary.
Both keep the input dtype: use float64 (``jax.enable_x64``) for pixel-exact work; in
float64 the result equals ``cv2.projectPoints`` to ~1e-12 px.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_finite, check_shape, check_transform, concrete_numpy

__all__ = [
    "DIST_LENGTHS",
    "distort_normalized",
    "distortion_jacobian",
    "pad_dist",
    "project_points",
    "project_points_unchecked",
]

DIST_LENGTHS = (0, 4, 5, 8, 12, 14)  # the lengths of OpenCV's distortion vector
_N_DIST = 12  # the terms this model evaluates (k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4)


def pad_dist(dist):
    """``dist`` (..., D) with D in ``DIST_LENGTHS`` as its first 12 terms (..., 12), missing
    terms zero. The tilt terms of D = 14 are dropped: callers refuse non-zero tilt first."""
    dist = jnp.asarray(dist)
    d = dist.shape[-1]
    if d not in DIST_LENGTHS:
        raise ValueError(f"dist: expected {DIST_LENGTHS} terms, got {d}")
    if d >= _N_DIST:
        return dist[..., :_N_DIST]
    pad = [(0, 0)] * (dist.ndim - 1) + [(0, _N_DIST - d)]
    return jnp.pad(dist, pad)


def _safe_recip(x):
    """1 / x, and 1 where x == 0 (OpenCV's ``z ? 1/z : 1``); gradients stay finite."""
    ok = x != 0
    return jnp.where(ok, 1.0 / jnp.where(ok, x, 1.0), 1.0)


def distort_normalized(x, y, dist12):
    """OpenCV's distortion of normalised coordinates x', y' (...,) with ``dist12`` (..., 12)
    broadcast against them: returns (x'', y''). A zero rational denominator
    (1 + k4 r^2 + k5 r^4 + k6 r^6 = 0) is read as 1 (finite placeholder)."""
    k = [dist12[..., i] for i in range(_N_DIST)]
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = k
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1.0 + k1 * r2 + k2 * r4 + k3 * r6) * _safe_recip(1.0 + k4 * r2 + k5 * r4 + k6 * r6)
    a1 = 2.0 * x * y
    xd = x * radial + p1 * a1 + p2 * (r2 + 2.0 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * a1 + s3 * r2 + s4 * r4
    return xd, yd


def distortion_jacobian(x, y, dist12):
    """``distort_normalized`` and its derivatives, analytic: ``(xd, yd, D, Dk)`` with
    ``D`` (..., 2, 2) = d(x'', y'') / d(x', y') and ``Dk`` (..., 2, 5) = d(x'', y'') /
    d(k1, k2, p1, p2, k3). Differentiating the model by hand keeps jitted refinements
    small: forward-mode autodiff through it compiles several times longer."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = (dist12[..., i] for i in range(_N_DIST))
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    num = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
    iden = _safe_recip(1.0 + k4 * r2 + k5 * r4 + k6 * r6)
    radial = num * iden
    # d radial / d r^2 by the quotient rule.
    d_num = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4
    d_den = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4
    d_rad = (d_num - radial * d_den) * iden
    xy = x * y
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy + s3 * r2 + s4 * r4
    dxx = (
        radial + 2.0 * x * x * d_rad + 2.0 * p1 * y + 6.0 * p2 * x + 2.0 * x * (s1 + 2.0 * s2 * r2)
    )
    dxy = 2.0 * xy * d_rad + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * y * (s1 + 2.0 * s2 * r2)
    dyx = 2.0 * xy * d_rad + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * x * (s3 + 2.0 * s4 * r2)
    dyy = (
        radial + 2.0 * y * y * d_rad + 6.0 * p1 * y + 2.0 * p2 * x + 2.0 * y * (s3 + 2.0 * s4 * r2)
    )
    D = jnp.stack([jnp.stack([dxx, dxy], -1), jnp.stack([dyx, dyy], -1)], -2)
    o = jnp.zeros_like(xd)
    Dk = jnp.stack(
        [
            jnp.stack(
                [x * r2 * iden, x * r4 * iden, 2.0 * xy, r2 + 2.0 * x * x, x * r6 * iden], -1
            ),
            jnp.stack(
                [y * r2 * iden, y * r4 * iden, r2 + 2.0 * y * y, 2.0 * xy + o, y * r6 * iden], -1
            ),
        ],
        -2,
    )
    return xd, yd, D, Dk


@jax.jit
def _project12(K, dist12, T_C_M, points_M):
    p_C = se3.transform_points_unchecked(T_C_M, points_M)
    z = p_C[..., 2]
    iz = _safe_recip(z)
    d = dist12[..., None, :]  # broadcast over the N points
    xd, yd = distort_normalized(p_C[..., 0] * iz, p_C[..., 1] * iz, d)
    u = K[..., 0, 0, None] * xd + K[..., 0, 2, None]
    v = K[..., 1, 1, None] * yd + K[..., 1, 2, None]
    return jnp.stack([u, v], axis=-1), z


def project_points_unchecked(K, dist, T_C_M, points_M):
    """Pixels ``uv`` (..., N, 2) and depths ``z`` (..., N) of ``points_M`` (..., N, 3).

    ``K`` (..., 3, 3) (fx, fy, cx, cy read), ``dist`` (..., D), D in ``DIST_LENGTHS``
    (padded to 12 here, the tilt terms of D = 14 ignored), ``T_C_M`` (..., 4, 4) the
    pose of the points' frame M in the camera frame C; leading dims broadcast. No checks:
    finite input gives finite output (see the module doc for Z = 0).
    """
    return _project12(K, pad_dist(dist), T_C_M, points_M)


def project_points(K, dist, T_C_M, points_M):
    """``cv2.projectPoints`` in JAX: pixels (..., N, 2) and depths Z (..., N) of points
    ``points_M`` (..., N, 3) of frame M seen through the camera pose ``T_C_M`` (..., 4, 4)
    with intrinsics ``K`` (..., 3, 3) and OpenCV's distortion vector ``dist`` (..., D),
    D in ``DIST_LENGTHS`` (``None``: no distortion). Leading dims broadcast.

    Raises ``ValueError`` naming the argument for a wrong shape, NaN/inf, a ``T_C_M``
    that is not a rigid transform, a ``K`` with a non-zero skew or a last row other than
    (0, 0, 1), non-positive focal lengths, or (D = 14) a tilted sensor.
    """
    K = se3.as_float(check_shape("K", K, (3, 3)))
    check_finite("K", K)
    a = concrete_numpy(K)
    if a is not None:
        if np.any(a[..., 0, 1] != 0):
            raise ValueError("K: a non-zero skew K[0, 1] is not supported (as in OpenCV)")
        if np.any(np.abs(a[..., 2, :] - np.array([0.0, 0.0, 1.0])) > 0):
            raise ValueError("K: the last row must be (0, 0, 1)")
        if np.any(a[..., 1, 0] != 0):
            raise ValueError("K: K[1, 0] must be 0")
        if not (np.all(a[..., 0, 0] > 0) and np.all(a[..., 1, 1] > 0)):
            raise ValueError("K: the focal lengths fx, fy must be > 0")
    if dist is None:
        dist = jnp.zeros((0,), K.dtype)
    dist = se3.as_float(check_shape("dist", dist, (None,)))
    if dist.shape[-1] not in DIST_LENGTHS:
        raise ValueError(f"dist: expected {DIST_LENGTHS} terms, got {dist.shape[-1]}")
    check_finite("dist", dist)
    d = concrete_numpy(dist)
    if d is not None and d.shape[-1] == 14 and np.any(d[..., 12:] != 0):
        raise ValueError(
            "dist: tilted sensors are not supported (tau_x, tau_y must be 0), got "
            f"{d[..., 12:].tolist()}"
        )
    T_C_M = se3.as_float(check_transform("T_C_M", T_C_M))
    points_M = se3.as_float(check_shape("points_M", points_M, (None, 3)))
    check_finite("points_M", points_M)
    dtype = jnp.result_type(K, dist, T_C_M, points_M)
    K, dist, T_C_M, points_M = (jnp.asarray(x, dtype) for x in (K, dist, T_C_M, points_M))
    return project_points_unchecked(K, dist, T_C_M, points_M)
