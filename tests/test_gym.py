"""Gymnasium adapters (squeeze_jax.gym) against gymnasium's own env checker."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import squeeze_jax as sj
from squeeze_jax.gym import SqueezeEnv, SqueezeVectorEnv

CFG = sj.EnvConfig(estimator="marker")


@pytest.fixture(scope="module")
def env():
    return SqueezeEnv(CFG)


def test_check_env_passes(env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # The only warnings: the state is unbounded (a Box from -inf to inf), by design.
    other = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert other == []


def test_seeded_episodes_repeat_and_stop_ends_them(env):
    o1, _ = env.reset(seed=5)
    a = [env.step(k) for k in (0, 3, 7)]
    o2, _ = env.reset(seed=5)
    b = [env.step(k) for k in (0, 3, 7)]
    np.testing.assert_array_equal(o1, o2)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:4] == y[1:4]
    assert env.observation_space.contains(o1)
    _, r, terminated, truncated, info = env.step(12)
    assert terminated and not truncated and np.isfinite(r) and "valid" in info
    with pytest.raises(ValueError, match="action"):
        env.step(13)


def test_vector_env_steps_and_resets_the_step_after_an_end():
    v = SqueezeVectorEnv(CFG, num_envs=3)
    obs, info = v.reset(seed=2)
    assert obs.shape == (3, v.env.obs_dim) and info["reset_ok"].all()
    obs, r, term, trunc, _ = v.step(np.array([12, 0, 12]))
    assert term.tolist() == [True, False, True]
    obs2, r2, term2, _, _ = v.step(np.array([0, 0, 0]))
    # Arms 0 and 2 ended: this step is their new episode's first observation.
    assert r2[0] == 0.0 and r2[2] == 0.0 and not term2[0] and not term2[2]
    assert v.observation_space.contains(obs2)
    with pytest.raises(ValueError, match="actions"):
        v.step(np.array([0, 1]))
