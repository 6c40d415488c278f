"""Policy and twin-Q MLPs for SAC-Discrete (Christodoulou 2019, Sec. 3).

In discrete SAC both networks map a state to one number per action:

* the policy outputs the logits of a categorical ``pi(.|s)`` ("the policy outputs a
  distribution over actions directly", change (i) of Sec. 3), and
* each of the two critics outputs ``Q(s, .)`` for all actions at once (change (ii)).

The twin critics are one ``flax.linen`` module vmapped over a leading ensemble axis of size 2,
so their parameters have shapes ``(2, ...)`` and one batched matmul evaluates both. Everything
here is pure: ``init(key)`` returns parameters, the ``*_apply`` functions are side-effect free.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

__all__ = [
    "MLP",
    "TwinQ",
    "NetworkParams",
    "SACNetworks",
    "make_networks",
    "select_action",
]

NUM_CRITICS = 2


class MLP(nn.Module):
    """ReLU MLP: ``len(hidden)`` hidden layers then a linear layer of ``out`` units."""

    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out)(x)


class TwinQ(nn.Module):
    """Two independent Q MLPs; returns ``Q`` of shape ``(2, *batch, num_actions)``."""

    hidden: Sequence[int]
    num_actions: int

    @nn.compact
    def __call__(self, obs):
        ensemble = nn.vmap(
            MLP,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=NUM_CRITICS,
        )
        return ensemble(self.hidden, self.num_actions, name="critics")(obs)


@struct.dataclass
class NetworkParams:
    """Parameters of both networks (a pytree)."""

    policy: dict
    q: dict


@dataclasses.dataclass(frozen=True)
class SACNetworks:
    """The two networks of SAC-Discrete as pure functions (Brax-style factory output).

    Attributes:
      obs_dim, num_actions, hidden: the architecture.
      init: ``key -> NetworkParams``.
      policy_apply: ``(policy_params, obs (..., obs_dim)) -> logits (..., num_actions)``.
      q_apply: ``(q_params, obs (..., obs_dim)) -> Q (2, ..., num_actions)``.
    """

    obs_dim: int
    num_actions: int
    hidden: tuple[int, ...]
    init: Callable[[jax.Array], NetworkParams]
    policy_apply: Callable[[dict, jax.Array], jax.Array]
    q_apply: Callable[[dict, jax.Array], jax.Array]


def make_networks(
    obs_dim: int, num_actions: int, hidden: Sequence[int] = (256, 256)
) -> SACNetworks:
    """Build the policy MLP and the twin-Q MLP (ReLU, ``hidden`` units per layer)."""
    obs_dim, num_actions, hidden = int(obs_dim), int(num_actions), tuple(int(h) for h in hidden)
    if obs_dim < 1:
        raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
    if num_actions < 2:
        raise ValueError(f"num_actions must be >= 2, got {num_actions}")
    if any(h < 1 for h in hidden):
        raise ValueError(f"hidden sizes must be positive, got {hidden}")
    policy = MLP(hidden, num_actions)
    q = TwinQ(hidden, num_actions)

    def init(key):
        k_pi, k_q = jax.random.split(key)
        dummy = jnp.zeros((1, obs_dim), jnp.float32)
        return NetworkParams(policy=policy.init(k_pi, dummy), q=q.init(k_q, dummy))

    return SACNetworks(
        obs_dim=obs_dim,
        num_actions=num_actions,
        hidden=hidden,
        init=init,
        policy_apply=policy.apply,
        q_apply=q.apply,
    )


def select_action(logits, key, deterministic=False):
    """Sample ``a ~ softmax(logits)`` or, if ``deterministic``, take ``argmax logits``.

    ``logits`` has shape ``(..., num_actions)``; returns int32 actions of shape ``(...)``.
    ``deterministic`` may be a Python bool or a traced boolean.
    """
    greedy = jnp.argmax(logits, axis=-1)
    sampled = jax.random.categorical(key, logits, axis=-1)
    return jnp.where(deterministic, greedy, sampled).astype(jnp.int32)
