"""Gymnasium adapters (squeeze_jax.rl.gym) against gymnasium's own env checker."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import squeeze_jax as sj
from squeeze_jax.rl.env import STOP
from squeeze_jax.rl.gym import SqueezeEnv, SqueezeVectorEnv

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


# ------------------------------------------------------------------------------ issue 29
# Item 22: the adapters refuse what Gymnasium leaves undefined or a careless caller gets
# wrong: a step after the episode's end, and actions that are not integers (a bool, a float,
# a float array), instead of paying rewards or truncating them.


@pytest.fixture(scope="module")
def venv():
    return SqueezeVectorEnv(CFG, num_envs=3)


def test_step_after_termination_raises_until_reset(env):
    """Before: every repeated stop after the first (reward -1) paid 4.0."""
    env.reset(seed=1)
    _, _, terminated, truncated, _ = env.step(STOP)
    assert terminated and not truncated
    for a in (STOP, 0):
        with pytest.raises(RuntimeError, match=r"^step: the episode has ended .*call reset"):
            env.step(a)
    env.reset(seed=1)
    _, _, terminated, _, _ = env.step(0)  # a new episode steps again
    assert not terminated


def test_step_after_truncation_raises_until_reset(env):
    """Before: steps after the truncation went on (n past max_steps)."""
    env.reset(seed=2)
    for k in range(CFG.max_steps):
        _, _, terminated, truncated, _ = env.step(k % 2)  # +x, -x, ...: stays in the box
        assert truncated == (k == CFG.max_steps - 1)
    with pytest.raises(RuntimeError, match=r"^step: the episode has ended"):
        env.step(0)
    obs, _ = env.reset(seed=2)
    assert obs[-1] == 0.0  # the step index of the new episode


@pytest.mark.parametrize(
    "bad",
    [True, False, np.bool_(True), 3.0, np.float32(2.0), np.array(2.5), "3", None, np.array([1])],
    ids=repr,
)
def test_single_env_refuses_non_integer_actions(env, bad):
    """Before: ``step(True)`` was action 1."""
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action: an integer in \[0, 12\], got "):
        env.step(bad)


def test_single_env_takes_python_and_numpy_integers(env):
    for a in (3, np.int64(3), np.int32(3), np.uint8(3), np.array(3)):
        env.reset(seed=0)
        obs, _, terminated, _, info = env.step(a)
        assert obs.shape == (env.env.obs_dim,) and not terminated and info["action_valid"]


@pytest.mark.parametrize(
    "bad",
    [
        np.array([2.7, 0.2, 1.9]),  # was truncated to [2, 0, 1]
        [2.7, 0.2, 1.9],
        np.array([2.0, 0.0, 1.0]),  # a float array even when whole
        np.array([True, False, True]),
        [1, True, 2],  # np.asarray makes this an int64 array
        [[1, 2], [3]],  # ragged
        np.array([1, 2, 13]),
        np.array([0, 1]),
    ],
    ids=repr,
)
def test_vector_env_refuses_float_and_bool_actions(venv, bad):
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"^actions: 3 integers in \[0, 12\], got "):
        venv.step(bad)


def test_vector_env_takes_integer_arrays_and_lists(venv):
    venv.reset(seed=0)
    for a in (np.array([2, 0, 1]), np.array([2, 0, 1], np.uint8), [2, 0, 1], (0, 1, 3)):
        obs, _, term, trunc, _ = venv.step(a)
        assert obs.shape == (3, venv.env.obs_dim) and not term.any() and not trunc.any()


def test_vector_env_resets_an_arm_the_step_after_its_truncation(venv):
    """NEXT_STEP autoreset for truncation as for termination: reward 0, not ended, the new
    episode's first observation (step index 0)."""
    venv.reset(seed=3)
    for k in range(CFG.max_steps):
        obs, r, term, trunc, _ = venv.step(np.array([k % 2, k % 2, STOP if k == 0 else k % 2]))
    assert trunc.tolist() == [True, True, False]  # arm 2 stopped at the first step
    obs, r, term, trunc, _ = venv.step(np.array([0, 0, 0]))
    assert r[:2].tolist() == [0.0, 0.0] and not term[:2].any() and not trunc[:2].any()
    assert obs[:2, -1].tolist() == [0.0, 0.0]  # step index of the new episodes
    obs, r, term, trunc, _ = venv.step(np.array([0, 0, 0]))
    assert obs[:2, -1].tolist() == pytest.approx([0.1, 0.1])  # the new episodes go on
