"""Smooth seeded fields: the systematic error of a "network instance".

A random Fourier field maps a view (direction and distance, ``view_features``) to a smooth
bias, so the same seed gives the same bias at the same view; ``se3_perturb`` applies a
small rotation and translation to a pose.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3

__all__ = ["fourier_field", "eval_field", "view_features", "se3_perturb"]


def fourier_field(key, n_in: int, n_out: int, n_features: int):
    """Parameters of a smooth random field R^n_in -> R^n_out with unit rms per output
    (random Fourier features of a unit-length squared-exponential kernel)."""
    k1, k2, k3 = jax.random.split(key, 3)
    # float32 whatever jax_enable_x64 says, so a seed gives the same field either way.
    f32 = jnp.float32
    omega = jax.random.normal(k1, (n_features, n_in), f32)
    phase = jax.random.uniform(k2, (n_features,), f32, minval=0.0, maxval=2 * np.pi)
    weight = jax.random.normal(k3, (n_features, n_out), f32) * float(np.sqrt(2.0 / n_features))
    return omega, phase, weight


def eval_field(field, x):
    """The field (``fourier_field``'s parameters) at ``x`` (..., n_in)."""
    omega, phase, weight = field
    return jnp.cos(x @ omega.T + phase) @ weight


def view_features(T_C_E, length, length_m):
    """Viewing direction (camera seen from E, unit vector in E) and distance, scaled."""
    t = T_C_E[:3, 3]
    dist = jnp.linalg.norm(t)
    v_E = -(T_C_E[:3, :3].T @ t) / jnp.maximum(dist, 1e-9)
    return jnp.concatenate([v_E / length, ((dist - 1.0) / length_m)[None]])


def se3_perturb(T, rotvec, trans):
    """Left-multiply T by a small motion: rotation about T's origin, then translation."""
    R = se3.exp_so3_unchecked(rotvec) @ T[:3, :3]
    return se3.make_unchecked(R, T[:3, 3] + trans)
