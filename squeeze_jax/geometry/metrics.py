"""Pose-accuracy metrics: ADD (paper Eq. 1) and translation / rotation errors."""

from __future__ import annotations

import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.checks import (
    check_broadcast,
    check_finite,
    check_shape,
    check_transform,
    finite_p,
    transform_p,
)

__all__ = ["add", "pose_error"]


def add_unchecked(points_E, T_C_E_true, T_C_E_est):
    p_true = se3.transform_points_unchecked(T_C_E_true, points_E)
    p_est = se3.transform_points_unchecked(T_C_E_est, points_E)
    return jnp.mean(jnp.linalg.norm(p_true - p_est, axis=-1), axis=-1)


def _sanitize(T, ok):
    return jnp.where(ok[..., None, None], T, jnp.eye(4, dtype=T.dtype))


def _guard(value, valid):
    """Invalid inputs (or a non-finite result) give +inf, the worst error, never NaN."""
    valid = valid & jnp.isfinite(value)
    return jnp.where(valid, value, jnp.inf), valid


def add(points_E, T_C_E_true, T_C_E_est, *, with_valid: bool = False):
    """Average distance of model points, paper Eq. 1 (metres).

    ``ADD = 1/M sum_i ||(R x_i + t) - (R^ x_i + t^)||`` for the M >= 1 points ``points_E``
    (M, 3) of the end-effector, moved by the true and the estimated pose (..., 4, 4);
    batch dims broadcast. Returns (...,).

    Eagerly, a non-finite point or a pose that is not a finite rigid transform raises a
    ``ValueError`` naming the argument. Inside ``jit`` they give ``+inf`` (and
    ``valid = False`` with ``with_valid=True``: returns ``(add, valid)``), never NaN.
    """
    points_E = check_shape("points_E", points_E, (None, 3))
    if points_E.shape[-2] < 1:
        raise ValueError("points_E: need at least one point")
    check_finite("points_E", points_E)
    T_C_E_true = check_transform("T_C_E_true", T_C_E_true)
    T_C_E_est = check_transform("T_C_E_est", T_C_E_est)
    check_broadcast({"T_C_E_true": T_C_E_true.shape[:-2], "T_C_E_est": T_C_E_est.shape[:-2]})
    points_E, T_C_E_true, T_C_E_est = map(jnp.asarray, (points_E, T_C_E_true, T_C_E_est))
    ok_p = jnp.all(finite_p(points_E, 2))
    ok_a, ok_b = transform_p(T_C_E_true), transform_p(T_C_E_est)
    P = jnp.where(ok_p, points_E, 0.0)
    d = add_unchecked(P, _sanitize(T_C_E_true, ok_a), _sanitize(T_C_E_est, ok_b))
    d, valid = _guard(d, ok_p & ok_a & ok_b)
    return (d, valid) if with_valid else d


def pose_error_unchecked(T_true, T_est):
    et = jnp.linalg.norm(T_true[..., :3, 3] - T_est[..., :3, 3], axis=-1)
    er = se3.geodesic_angle_unchecked(T_true[..., :3, :3], T_est[..., :3, :3])
    return et, er


def pose_error(T_true, T_est, *, with_valid: bool = False):
    """Translation error (metres, Euclidean) and rotation error (radians, geodesic angle
    of ``R_true^T R_est``) between two poses (..., 4, 4); the paper's εt and εr.

    Eagerly, a pose that is not a finite rigid transform raises a ``ValueError`` naming
    the argument. Inside ``jit`` it gives ``+inf`` errors (and ``valid = False`` with
    ``with_valid=True``: returns ``(et, er, valid)``), never NaN; so does a result that
    overflows (translations near the dtype's maximum).
    """
    T_true = check_transform("T_true", T_true)
    T_est = check_transform("T_est", T_est)
    check_broadcast({"T_true": T_true.shape[:-2], "T_est": T_est.shape[:-2]})
    T_true, T_est = jnp.asarray(T_true), jnp.asarray(T_est)
    ok_a, ok_b = transform_p(T_true), transform_p(T_est)
    et, er = pose_error_unchecked(_sanitize(T_true, ok_a), _sanitize(T_est, ok_b))
    valid = ok_a & ok_b & jnp.isfinite(et) & jnp.isfinite(er)
    et, er = jnp.where(valid, et, jnp.inf), jnp.where(valid, er, jnp.inf)
    return (et, er, valid) if with_valid else (et, er)
