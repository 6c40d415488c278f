"""The checks the public pose solvers run on their inputs at the Python boundary.

Shapes are checked always, values (finite, weights >= 0) on concrete input; a bad input
raises ``ValueError`` naming the argument.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_finite, check_int, check_shape, concrete_numpy

__all__ = ["check_array", "check_iters", "check_n", "check_weights"]


def check_array(name, x, trailing):
    x = se3.as_float(check_shape(name, x, trailing))
    check_finite(name, x)
    return x


def check_n(name, x, n, axis):
    if x.shape[axis] != n:
        raise ValueError(
            f"{name}: expected {n} points (to match the other inputs), got shape {x.shape}"
        )


def check_weights(weights, n, dtype):
    if weights is None:
        return jnp.ones((n,), dtype)
    weights = check_array("weights", weights, (None,))
    check_n("weights", weights, n, -1)
    a = concrete_numpy(weights)
    if a is not None and np.any(a < 0):
        raise ValueError("weights: must be >= 0")
    return weights


def check_iters(iters):
    return check_int("iters", iters, minimum=0)
