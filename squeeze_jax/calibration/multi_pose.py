"""``calibrate_multi``: one ``T_C_R`` from K simultaneous end-effector pose estimates."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.poses import all_rigid, check_poses, chordal_mean, sanitize_poses
from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_finite, check_shape, concrete_numpy
from squeeze_jax.core.linalg import as_common_dtype
from squeeze_jax.geometry.registration import register_single

__all__ = ["calibrate_multi", "calibrate_multi_unchecked"]

_MULTI_METHODS = ("points", "chordal")


def _multi_single(T_C_E, T_R_E, P, w, method):
    dt = T_C_E.dtype
    eye = jnp.eye(4, dtype=dt)
    K = T_C_E.shape[0]
    ok_in = (
        all_rigid(T_C_E) & all_rigid(T_R_E) & jnp.all(jnp.isfinite(P)) & jnp.all(jnp.isfinite(w))
    )
    T_C_E, T_R_E = sanitize_poses(T_C_E), sanitize_poses(T_R_E)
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
        T = chordal_mean(T_C_E @ se3.inverse_unchecked(T_R_E), wk)
    ok = ok & ok_in & (K >= 1) & jnp.all(jnp.isfinite(T))
    return jnp.where(ok, T, eye), ok


@functools.partial(jax.jit, static_argnames=("method",))
def calibrate_multi_unchecked(T_C_E, T_R_E, points_E, weights, method="points"):
    f = functools.partial(_multi_single, method=method)
    return jnp.vectorize(f, signature="(k,4,4),(k,4,4),(m,3),(k,m)->(4,4),()")(
        T_C_E, T_R_E, points_E, weights
    )


def calibrate_multi(T_C_E, T_R_E, points_E=None, weights=None, *, method="points"):
    """One ``T_C_R`` from K simultaneous estimates. Returns ``(T_C_R (..., 4, 4), valid)``.

    ``T_C_E`` (..., K, 4, 4) end-effector poses in the camera (estimated), ``T_R_E``
    (..., K, 4, 4) forward kinematics, ``points_E`` (..., M, 3) model points on the
    end-effector, ``weights`` (..., K, M) optional (0 ignores a point; default ones).

    * ``"points"``: weighted Kabsch registration of the K*M pairs ``T_R_E_k p_i`` (in R)
      -> ``T_C_E_k p_i`` (in C), i.e. ``argmin sum w_ki ||T_C_R T_R_E_k p_i - T_C_E_k p_i||^2``.
      Needs non-collinear points overall (see ``geometry.register``).
    * ``"chordal"``: chordal L2 mean of ``T_C_R_k = T_C_E_k inv(T_R_E_k)``: SVD projection of
      the (weighted) sum of rotations, (weighted) mean of translations; pose weight
      ``mean_i w_ki``. ``points_E`` is not needed.

    ``valid`` is False (identity placeholder) where a pose fails ``checks.transform_p``,
    ``points_E`` or ``weights`` are not finite, all weights are 0, the points are degenerate
    (``"points"``) or the result is not finite; eagerly, bad input raises ``ValueError``.
    """
    if method not in _MULTI_METHODS:
        raise ValueError(f"method: expected one of {_MULTI_METHODS}, got {method!r}")
    T_C_E = check_poses("T_C_E", T_C_E)
    K = T_C_E.shape[-3]
    T_R_E = check_poses("T_R_E", T_R_E, K)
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
    T_C_E, T_R_E, points_E, weights = as_common_dtype(T_C_E, T_R_E, points_E, weights)
    return calibrate_multi_unchecked(T_C_E, T_R_E, points_E, weights, method=method)
