"""Gymnasium adapters of the environment: ``SqueezeEnv`` (one arm) and ``SqueezeVectorEnv``.

Both wrap ``sj.make_env(config)``'s pure, jitted ``reset`` and ``step``; the JAX keys come
from the Gymnasium generator (``reset(seed=...)`` seeds it), so a seeded episode repeats
exactly. Observations are the environment's float32 state (``env.obs_dim``), actions the
13 discrete moves (``Discrete(13)``, 12 = stop). ``info`` carries the environment's flags
(``valid``, ``infeasible``, ``action_valid``, ...) as Python scalars, arrays as numpy.

    import gymnasium as gym
    from squeeze_jax.rl.gym import SqueezeEnv
    env = SqueezeEnv(sj.EnvConfig(estimator="marker"))
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

``SqueezeVectorEnv(config, num_envs)`` steps ``num_envs`` arms in one jitted call and
resets an arm on the step after it ends, terminated or truncated (Gymnasium's ``NEXT_STEP``
autoreset: that step returns the new episode's first observation, reward 0, not ended).

Mistakes are refused, not guessed at: an action must be an integer (a Python ``int``, a numpy
integer scalar or, for the vector env, an integer array): a bool, a float or a float array is
a ``ValueError`` naming ``action`` / ``actions``, never truncated to an integer. After
``SqueezeEnv``'s episode has ended (terminated or truncated), ``step`` raises a
``RuntimeError`` until ``reset`` (Gymnasium leaves that step undefined; the environment would
go on paying rewards for an episode that is over).
"""

from __future__ import annotations

import numbers

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from squeeze_jax.rl.env import EnvConfig, make_env

__all__ = ["SqueezeEnv", "SqueezeVectorEnv"]


def _key(rng: np.random.Generator):
    return jax.random.PRNGKey(int(rng.integers(0, 2**31 - 1)))


def _spaces(env):
    obs = spaces.Box(-np.inf, np.inf, (env.obs_dim,), np.float32)
    return obs, spaces.Discrete(env.num_actions)


def _is_int(x) -> bool:
    """A Python or numpy integer, or an integer numpy array: not a bool, not a float."""
    if isinstance(x, bool | np.bool_):
        return False
    if isinstance(x, numbers.Integral):
        return True
    return isinstance(x, np.ndarray | np.generic) and np.issubdtype(x.dtype, np.integer)


def _action(action, n: int) -> int:
    """One action as a Python int in [0, n), or ``ValueError`` naming ``action``."""
    if not (_is_int(action) and np.ndim(action) == 0 and 0 <= int(action) < n):
        raise ValueError(f"action: an integer in [0, {n - 1}], got {action!r}")
    return int(action)


def _actions(actions, num_envs: int, n: int) -> np.ndarray:
    """``num_envs`` actions as int32 (num_envs,), or ``ValueError`` naming ``actions``: an
    integer array, or a sequence of integers (a bool or a float among them is refused)."""
    want = f"actions: {num_envs} integers in [0, {n - 1}], got {actions!r}"
    try:
        a = np.asarray(actions)
    except (ValueError, TypeError):  # a ragged list
        raise ValueError(want) from None
    ints = np.issubdtype(a.dtype, np.integer)
    if ints and not isinstance(actions, np.ndarray):  # a list: [1, True] is an int64 array
        ints = all(_is_int(x) for x in np.asarray(actions, dtype=object).reshape(-1))
    if not ints or a.shape != (num_envs,) or not np.all((a >= 0) & (a < n)):
        raise ValueError(want)
    return a.astype(np.int32)


def _info(info) -> dict:
    """Scalars as Python numbers, arrays (e.g. the estimate) as numpy."""
    out = {}
    for k, v in info.items():
        a = np.asarray(v)
        out[k] = a.item() if a.size == 1 else a
    return out


class SqueezeEnv(gymnasium.Env):
    """One arm of ``sj.make_env(config)`` behind Gymnasium's ``Env`` API."""

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None):
        self.env = make_env(config)
        self.observation_space, self.action_space = _spaces(self.env)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self._state = None
        self._ended = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state, obs = self._reset(_key(self.np_random))
        self._ended = False
        return np.asarray(obs, np.float32), {"reset_ok": bool(self._state.reset_ok)}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("step: call reset first")
        a = jnp.asarray(_action(action, self.action_space.n), jnp.int32)
        if self._ended:
            raise RuntimeError("step: the episode has ended (terminated or truncated); call reset")
        self._state, obs, r, _, info = self._step(_key(self.np_random), self._state, a)
        info = _info(info)
        terminated, truncated = bool(info.pop("terminated")), bool(info.pop("truncated"))
        self._ended = terminated or truncated
        return np.asarray(obs, np.float32), float(r), terminated, truncated, info


class SqueezeVectorEnv(VectorEnv):
    """``num_envs`` arms stepped together in one jitted call (``NEXT_STEP`` autoreset)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, config: EnvConfig | None = None, num_envs: int = 8):
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs: an integer >= 1, got {num_envs!r}")
        self.env = make_env(config)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self.env)
        self.observation_space = spaces.Box(
            -np.inf, np.inf, (num_envs, self.env.obs_dim), np.float32
        )
        self.action_space = spaces.MultiDiscrete(np.full(num_envs, self.env.num_actions))
        env = self.env

        def step(keys, state, actions, ended):
            k_step, k_reset = jax.vmap(jax.random.split, out_axes=1)(keys)
            new, obs, r, _, info = jax.vmap(env.step)(k_step, state, actions)
            s0, o0 = jax.vmap(env.reset)(k_reset)
            pick = lambda a, b: jnp.where(  # noqa: E731
                ended.reshape(ended.shape + (1,) * (a.ndim - 1)), a, b
            )
            new = jax.tree_util.tree_map(pick, s0, new)
            obs = pick(o0, obs)
            r = jnp.where(ended, 0.0, r)
            term = jnp.where(ended, False, info["terminated"])
            trunc = jnp.where(ended, False, info["truncated"])
            return new, obs, r, term, trunc, info

        self._reset = jax.jit(jax.vmap(env.reset))
        self._step = jax.jit(step)
        self._state = None
        self._ended = np.zeros(num_envs, bool)
        self._rng = np.random.default_rng()

    def _keys(self):
        return jax.random.split(_key(self._rng), self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._state, obs = self._reset(self._keys())
        self._ended = np.zeros(self.num_envs, bool)
        return np.asarray(obs, np.float32), {"reset_ok": np.asarray(self._state.reset_ok)}

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("step: call reset first")
        a = _actions(actions, self.num_envs, self.env.num_actions)
        ended = jnp.asarray(self._ended)
        self._state, obs, r, term, trunc, info = self._step(
            self._keys(), self._state, jnp.asarray(a, jnp.int32), ended
        )
        term, trunc = np.asarray(term), np.asarray(trunc)
        self._ended = term | trunc
        infos = {k: np.asarray(v) for k, v in info.items() if k not in ("terminated", "truncated")}
        return np.asarray(obs, np.float32), np.asarray(r, np.float32), term, trunc, infos
