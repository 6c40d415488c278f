"""Hand-eye calibration from estimated end-effector poses."""

from __future__ import annotations

import jax.numpy as jnp

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_broadcast, check_transform, finite_p, transform_p

__all__ = ["calibrate"]


def calibrate_unchecked(T_C_E, T_R_E):
    return T_C_E @ se3.inverse_unchecked(T_R_E)


def calibrate(T_C_E, T_R_E, *, with_valid: bool = False):
    """Single-pose eye-to-hand calibration, paper Eq. 4: ``T_C_R = T_C_E @ inv(T_R_E)``.

    ``T_C_E`` (..., 4, 4) is the (estimated) end-effector pose in the camera, ``T_R_E``
    (..., 4, 4) the forward kinematics; batch dims broadcast. Eagerly, an input that is not
    a finite rigid transform raises a ``ValueError`` naming it. With ``with_valid=True``
    returns ``(T_C_R, valid)``; inside ``jit`` such inputs (non-finite, a rotation block
    that is not a rotation, a last row other than (0, 0, 0, 1)) or an overflowing result
    give ``valid = False`` and the identity instead of NaN.
    """
    T_C_E = check_transform("T_C_E", T_C_E)
    T_R_E = check_transform("T_R_E", T_R_E)
    check_broadcast({"T_C_E": T_C_E.shape[:-2], "T_R_E": T_R_E.shape[:-2]})
    T_C_E, T_R_E = jnp.asarray(T_C_E), jnp.asarray(T_R_E)
    valid = transform_p(T_C_E) & transform_p(T_R_E)
    T_C_R = calibrate_unchecked(T_C_E, T_R_E)
    valid = valid & finite_p(T_C_R, 2)
    T_C_R = jnp.where(valid[..., None, None], T_C_R, jnp.eye(4, dtype=T_C_R.dtype))
    return (T_C_R, valid) if with_valid else T_C_R
