"""The paper's terminal reward (Eq. 2-3)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from squeeze_jax._checks import as_array, check_finite, concrete_numpy

__all__ = ["reward", "discrete_reward"]


def discrete_reward(add_n, add_0):
    """Eq. 2: 8 if ADD_n < ADD_0; 4 if ADD_0 <= ADD_n < 2 ADD_0; 2 if < 4 ADD_0; else 1."""
    add_n, add_0 = jnp.asarray(add_n), jnp.asarray(add_0)
    return jnp.where(
        add_n < add_0,
        8.0,
        jnp.where(add_n < 2 * add_0, 4.0, jnp.where(add_n < 4 * add_0, 2.0, 1.0)),
    )


def reward(add_n, add_0, n):
    """Eq. 3: reward of a stop action taken as the ``n``-th action (n = 1: the first).

    -1 for a stop as the very first action, ``discrete_reward(add_n, add_0)`` for a later
    stop. Non-stop steps get 0, which the environment applies. ``add_0`` is the estimate's
    ADD at the initial pose. Broadcasts. An ADD of ``+inf`` (an invalid estimate) gives the
    lowest reward, 1; eagerly a NaN ADD raises a ``ValueError`` (inside ``jit`` it gives 1).
    """
    for name, x in (("add_n", add_n), ("add_0", add_0)):
        a = concrete_numpy(as_array(name, x))
        if a is not None and np.any(np.isnan(a)):
            raise ValueError(f"{name}: contains NaN (an invalid estimate's ADD is +inf)")
    check_finite("n", n)
    n = jnp.asarray(n)
    return jnp.where(n <= 1, -1.0, discrete_reward(add_n, add_0))
