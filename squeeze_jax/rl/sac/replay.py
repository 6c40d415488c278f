"""A uniform replay buffer as a JAX pytree (fixed-capacity ring of transitions).

The buffer is a :class:`ReplayBuffer` dataclass holding one array per transition field with
a leading ``capacity`` axis, the next insertion index and the number of filled slots. All
functions are pure and jittable: ``add_batch`` returns a new buffer (under ``jax.jit`` with
buffer donation XLA updates it in place), ``sample`` draws uniformly with replacement from the
filled slots only. The capacity is the static leading dimension of the arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["Transition", "ReplayBuffer", "init", "add_batch", "sample"]


@struct.dataclass
class Transition:
    """One transition ``(s, a, r, s', terminated)``, or a batch of them (leading axes).

    ``next_obs`` is the true successor observation returned by ``env.step`` (before any
    auto-reset), and ``terminated`` is the true-terminal flag (not ``done``), so that a
    time-limit truncation still bootstraps (see :func:`squeeze_jax.rl.sac.losses.critic_target`).
    """

    obs: jax.Array  # (..., obs_dim) float32
    action: jax.Array  # (...,) int32
    reward: jax.Array  # (...,) float32
    next_obs: jax.Array  # (..., obs_dim) float32
    terminated: jax.Array  # (...,) bool


@struct.dataclass
class ReplayBuffer:
    """Ring buffer: ``data`` fields have a leading axis of length ``capacity``."""

    data: Transition
    insert_pos: jax.Array  # int32 scalar, next slot to write
    size: jax.Array  # int32 scalar, number of filled slots (<= capacity)

    @property
    def capacity(self) -> int:
        return self.data.reward.shape[-1]


def init(capacity: int, obs_dim: int, obs_dtype=jnp.float32) -> ReplayBuffer:
    """An empty buffer with room for ``capacity`` transitions of ``obs_dim``-D observations."""
    capacity, obs_dim = int(capacity), int(obs_dim)
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    if obs_dim < 1:
        raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
    data = Transition(
        obs=jnp.zeros((capacity, obs_dim), obs_dtype),
        action=jnp.zeros((capacity,), jnp.int32),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, obs_dim), obs_dtype),
        terminated=jnp.zeros((capacity,), jnp.bool_),
    )
    return ReplayBuffer(data=data, insert_pos=jnp.int32(0), size=jnp.int32(0))


def add_batch(buffer: ReplayBuffer, transitions: Transition) -> ReplayBuffer:
    """Write a batch of ``n`` transitions (leading axis ``n``) at the insertion pointer.

    Slots ``insert_pos, ..., insert_pos + n - 1`` (mod capacity) are overwritten, so once full
    the oldest transitions are replaced first. ``n`` must not exceed the capacity.
    """
    n = transitions.reward.shape[0]
    if n > buffer.capacity:
        raise ValueError(f"cannot add {n} transitions to a buffer of capacity {buffer.capacity}")
    idx = (buffer.insert_pos + jnp.arange(n, dtype=jnp.int32)) % buffer.capacity
    data = jax.tree_util.tree_map(
        lambda store, x: store.at[idx].set(x.astype(store.dtype)), buffer.data, transitions
    )
    return ReplayBuffer(
        data=data,
        insert_pos=(buffer.insert_pos + n) % buffer.capacity,
        size=jnp.minimum(buffer.size + n, buffer.capacity).astype(jnp.int32),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """Draw ``batch_size`` transitions uniformly (with replacement) from the filled slots.

    On an empty buffer it returns copies of slot 0 (zeros); callers gate updates on
    ``buffer.size >= batch_size``.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda store: store[idx], buffer.data)
