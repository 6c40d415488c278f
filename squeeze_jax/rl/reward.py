"""The paper's terminal reward (Eq. 2-3), and our dense log-ratio alternative."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.checks import as_array, check_finite, concrete_numpy

__all__ = ["reward", "discrete_reward", "log_ratio_reward", "LOG_RATIO_CLIP"]

# The log-ratio reward's bound: a move that changes the ADD by more than e^2 (7.4x), or into
# or out of an invalid estimate, earns ±2.
LOG_RATIO_CLIP = 2.0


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


def log_ratio_reward(add_before, add_after, clip: float = LOG_RATIO_CLIP):
    """A move's dense reward: log(ADD_before / ADD_after), clipped to [-clip, clip].

    Our extension of Eq. 2-3 (``EnvConfig(reward="log_ratio")``): summed over an episode it
    telescopes to log(ADD_0 / ADD_n), so the return measures how much the error fell
    (Eq. 2 pays 8 for any fall, however small). An invalid estimate's ADD is ``+inf``:
    a move into one earns ``-clip``, out of one ``+clip``, between two 0. Broadcasts;
    eagerly a NaN or negative ADD raises a ``ValueError``.
    """
    if not (np.isfinite(clip) and clip > 0):
        raise ValueError(f"clip: must be a positive number, got {clip}")
    for name, x in (("add_before", add_before), ("add_after", add_after)):
        a = concrete_numpy(as_array(name, x))
        if a is not None and (np.any(np.isnan(a)) or np.any(a < 0)):
            raise ValueError(f"{name}: an ADD is >= 0 (an invalid estimate's is +inf)")
    b, a = jnp.asarray(add_before), jnp.asarray(add_after)
    tiny = jnp.finfo(jnp.result_type(b, a, jnp.float32)).tiny
    r = jnp.log(jnp.maximum(b, tiny)) - jnp.log(jnp.maximum(a, tiny))
    both_inf = jnp.isinf(b) & jnp.isinf(a)
    return jnp.where(both_inf | jnp.isnan(r), 0.0, jnp.clip(r, -clip, clip))
