"""The pose-tuning MDP: actions, reward, truncation, infeasible moves, plug-in estimators."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import squeeze_jax as sj
from squeeze_jax.rl.env import STOP, EnvConfig, continuous_rpy, make_env


def _oracle_estimator(key, scene, q):
    """A perfect estimator (for tests): the truth."""
    del key
    return scene.T_C_R @ sj.kinematics.fk_unchecked(scene, q), jnp.array(True)


def _offset_estimator(key, scene, q):
    """The truth shifted by 1 cm along the camera x axis: ADD is 1 cm at every pose."""
    T, ok = _oracle_estimator(key, scene, q)
    return T.at[0, 3].add(0.01), ok


@pytest.fixture(scope="module")
def env(scene):
    return make_env(EnvConfig(estimator="zero_shot"), scene)


@pytest.fixture(scope="module")
def fns(env):
    chex.clear_trace_counter()
    reset = jax.jit(jax.vmap(env.reset))
    vstep = jax.vmap(env.step)
    step = jax.jit(chex.assert_max_traces(lambda k, s, a: vstep(k, s, a), n=1))
    return reset, step


def test_reset_and_observation(env, fns):
    reset, _ = fns
    state, obs = reset(jax.random.split(jax.random.PRNGKey(0), 8))
    chex.assert_shape(obs, (8, 13))
    chex.assert_tree_all_finite(obs)
    assert bool(jnp.all(state.reset_ok)) and bool(jnp.all(state.est_valid))
    assert state.n.tolist() == [0] * 8 and np.all(np.asarray(obs[:, 12]) == 0)
    # Base pose normalised to the initial box: within [-1, 1] at reset.
    assert float(jnp.max(jnp.abs(obs[:, :6]))) <= 1.0 + 1e-4
    np.testing.assert_allclose(state.add_0, state.add_n)
    T_true = env.scene.T_C_R @ state.T_R_E
    np.testing.assert_allclose(
        state.add_0, sj.add(env.scene.points_E, T_true, state.T_C_E_hat), rtol=1e-5
    )
    # env.reward_add (for estimates taken outside the env) is the same ADD; invalid -> inf.
    ra = jax.vmap(env.reward_add)
    np.testing.assert_allclose(ra(state.T_R_E, state.T_C_E_hat, state.est_valid), state.add_0)
    assert bool(jnp.all(jnp.isinf(ra(state.T_R_E, state.T_C_E_hat, ~state.est_valid))))


def test_each_action_moves_the_commanded_pose_by_one_step(env, fns):
    reset, step = fns
    keys = jax.random.split(jax.random.PRNGKey(1), 12)
    state, _ = reset(keys)
    new, obs, r, done, info = step(keys, state, jnp.arange(12, dtype=jnp.int32))
    assert not bool(jnp.any(info["infeasible"]))
    d = np.asarray(new.pose6_cmd - state.pose6_cmd)
    expect = np.zeros((12, 6))
    for a in range(12):
        expect[a, a // 2] = (env.step_t if a < 6 else env.step_r) * (1 if a % 2 == 0 else -1)
    np.testing.assert_allclose(d, expect, atol=1e-6)
    # The arm really went there (IK within tolerance).
    et, er = sj.pose_error(sj.se3.from_pose6(new.pose6_cmd), new.T_R_E)
    assert float(et.max()) < 1e-4 and float(er.max()) < np.deg2rad(0.05)
    assert r.tolist() == [0.0] * 12 and not bool(jnp.any(done))
    assert obs[:, 12].tolist() == pytest.approx([0.1] * 12)


def test_stop_rewards_and_truncation(scene):
    env = make_env(EnvConfig(estimator=_offset_estimator, max_steps=3), scene)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    k = jax.random.PRNGKey(2)
    s, _ = reset(k)
    np.testing.assert_allclose(s.add_0, 0.01, rtol=1e-4)
    s1, _, r, done, info = step(k, s, STOP)
    assert float(r) == -1.0 and bool(done) and bool(info["terminated"])
    assert not bool(info["truncated"])
    np.testing.assert_array_equal(s1.q, s.q)  # stop does not move
    s1, _, r, done, _ = step(k, s, 0)
    s2, _, r, done, info = step(k, s1, STOP)
    # ADD_n == ADD_0 up to float rounding: 8 or 4 by Eq. 2 (the boundary), never less.
    assert float(r) in (4.0, 8.0)
    s2, _, r, done, info = step(k, s1, 1)
    s3, _, r, done, info = step(k, s2, 0)
    assert float(r) == 0.0 and bool(done) and bool(info["truncated"])
    # The step index is observed, so the limit is part of the MDP: terminal (Pardo et al.).
    assert bool(info["terminated"])
    env2 = make_env(
        EnvConfig(estimator=_offset_estimator, max_steps=3, time_limit="truncate"), scene
    )
    s, _ = env2.reset(k)
    for a in (0, 1, 0):
        s, _, r, done, info = env2.step(k, s, a)
    assert bool(done) and bool(info["truncated"]) and not bool(info["terminated"])


def test_infeasible_move_leaves_the_arm_in_place(scene):
    # A huge translation step leaves the camera image: refused, flagged, arm unchanged.
    env = make_env(EnvConfig(estimator="zero_shot", step_t=0.6), scene)
    k = jax.random.PRNGKey(3)
    s, _ = env.reset(k)
    s1, _, r, done, info = jax.jit(env.step)(k, s, 0)  # +x by 0.6 m: beyond the image
    assert bool(info["infeasible"])
    np.testing.assert_array_equal(s1.q, s.q)
    np.testing.assert_array_equal(s1.pose6_cmd, s.pose6_cmd)
    assert int(s1.n) == 1 and float(r) == 0.0


def test_base_rotation_mode_rotates_about_base_axes(scene):
    env = make_env(EnvConfig(estimator="zero_shot", rotation_mode="base"), scene)
    k = jax.random.PRNGKey(4)
    s, _ = env.reset(k)
    s1, _, _, _, info = jax.jit(env.step)(k, s, 10)  # +rz about the base z axis
    assert not bool(info["infeasible"])
    R0, R1 = s.T_R_E[:3, :3], s1.T_R_E[:3, :3]
    np.testing.assert_allclose(R1 @ R0.T, sj.se3.exp_so3(jnp.array([0, 0, env.step_r])), atol=1e-4)
    np.testing.assert_allclose(s1.T_R_E[:3, 3], s.T_R_E[:3, 3], atol=1e-4)


def test_observation_without_step_index_and_plugged_estimator(scene):
    env = make_env(EnvConfig(estimator=_oracle_estimator, include_step=False), scene)
    s, obs = env.reset(jax.random.PRNGKey(5))
    chex.assert_shape(obs, (12,))
    assert env.obs_dim == 12
    np.testing.assert_allclose(s.T_C_E_hat, scene.T_C_R @ s.T_R_E, atol=1e-6)


def test_continuous_rpy_picks_the_branch_near_the_reference():
    p = jnp.array([0.1, np.deg2rad(185.0), -0.2])  # beyond ry = 180°: default branch wraps
    R = sj.se3.rpy_to_matrix(p)
    np.testing.assert_allclose(continuous_rpy(R, (0.0, np.pi, 0.0)), p, atol=1e-5)
    np.testing.assert_allclose(
        sj.se3.rpy_to_matrix(continuous_rpy(R, (0.0, 0.0, 0.0))), R, atol=1e-5
    )


def _pose_dependent_offset_estimator(key, scene, q):
    """The truth shifted along the camera x axis by 1 cm + |x| + |y| of E in the camera:
    the ADD is that shift, and a move across the view changes it."""
    T, ok = _oracle_estimator(key, scene, q)
    return T.at[0, 3].add(0.01 + jnp.abs(T[0, 3]) + jnp.abs(T[1, 3])), ok


def test_log_ratio_reward_pays_each_move_and_telescopes(scene):
    env = make_env(
        EnvConfig(estimator=_pose_dependent_offset_estimator, reward="log_ratio", max_steps=4),
        scene,
    )
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    k = jax.random.PRNGKey(3)
    s, _ = reset(k)
    _, _, r, done, _ = step(k, s, STOP)
    assert float(r) == 0.0 and bool(done)  # a stop earns nothing, even as the first action
    total, adds = 0.0, [float(s.add_n)]
    for a in (0, 0, 1):  # +x, +x, -x
        s, _, r, done, info = step(k, s, a)
        assert not bool(info["infeasible"])
        adds.append(float(s.add_n))
        np.testing.assert_allclose(float(r), np.log(adds[-2] / adds[-1]), rtol=1e-3, atol=1e-6)
        total += float(r)
    assert min(abs(np.log(a / b)) for a, b in zip(adds, adds[1:])) > 1e-3  # each changed it
    _, _, r, done, _ = step(k, s, STOP)
    assert float(r) == 0.0 and bool(done)
    np.testing.assert_allclose(total, np.log(float(s.add_0) / adds[-1]), rtol=1e-3, atol=1e-6)


def test_bad_configuration_fails_at_once():
    with pytest.raises(ValueError, match="estimator: unknown estimator 'dope'"):
        make_env(EnvConfig(estimator="dope"))
    with pytest.raises(ValueError, match="rotation_mode"):
        make_env(EnvConfig(rotation_mode="quaternion"))
    with pytest.raises(ValueError, match="max_steps"):
        make_env(EnvConfig(max_steps=0))
    with pytest.raises(ValueError, match="step_t"):
        make_env(EnvConfig(step_t=-0.1))
    with pytest.raises(ValueError, match="reward: 'paper' or 'log_ratio'"):
        make_env(EnvConfig(reward="dense"))


def _rot_offset_estimator(key, scene, q):
    """The truth rotated by 1° about the camera x axis: a pure rotation error."""
    T, ok = _oracle_estimator(key, scene, q)
    c, s = np.cos(np.deg2rad(1.0)), np.sin(np.deg2rad(1.0))
    R = jnp.array([[1, 0, 0], [0, c, -s], [0, s, c]], T.dtype)
    return T.at[:3, :3].set(R @ T[:3, :3]), ok


def test_workspace_reward_points_score_the_calibration_over_the_workspace(scene):
    """reward_points="workspace": ADD of the base-frame grid under T_C_R_hat (numpy)."""
    env = make_env(EnvConfig(estimator=_rot_offset_estimator, reward_points="workspace"), scene)
    s, _ = env.reset(jax.random.PRNGKey(2))
    T_C_R = np.asarray(scene.T_C_R, np.float64)
    T_hat = np.asarray(s.T_C_E_hat, np.float64) @ np.linalg.inv(np.asarray(s.T_R_E, np.float64))
    X = np.c_[sj.rl.env.WORKSPACE_POINTS_R, np.ones(27)]
    ref = np.mean(np.linalg.norm((X @ T_C_R.T - X @ T_hat.T)[:, :3], axis=-1))
    np.testing.assert_allclose(float(s.add_0), ref, rtol=1e-4)
    # The same rotation error scored on the gripper is much smaller (no lever arm).
    env_ee = make_env(EnvConfig(estimator=_rot_offset_estimator), scene)
    s_ee, _ = env_ee.reset(jax.random.PRNGKey(2))
    assert float(s_ee.add_0) < 0.5 * float(s.add_0)
    with pytest.raises(ValueError, match="reward_points"):
        make_env(EnvConfig(reward_points="gripper"))


def test_step_and_move_reject_bad_actions_eagerly(env, fns):
    """Issue 12: -1, 13, 100 (stay and re-measure), -100 (acted as 0), 2.7 (acted as 2) were
    accepted; an action array raised a scan carry TypeError."""
    state, _ = fns[0](jax.random.split(jax.random.PRNGKey(0), 8))
    s = jax.tree_util.tree_map(lambda x: x[0], state)
    for action in (-1, 13, 100, -100, 2.7, 2.0, np.float32(3.0), True, np.array([1, 2])):
        with pytest.raises(ValueError, match="action: expected an integer scalar in"):
            env.step(jax.random.PRNGKey(1), s, action)
        with pytest.raises(ValueError, match="action: expected an integer scalar in"):
            env.move(s, action)
    for action in (None, "3", jnp.array(-1), np.int64(13), jnp.array([[3]])):
        with pytest.raises(ValueError, match="action: expected an integer scalar in"):
            env.step(jax.random.PRNGKey(1), s, action)


def test_out_of_range_actions_under_jit_are_refused_moves(env, fns):
    """A traced action outside [0, 12] does not act: no motion, no new image, no stop;
    info["infeasible"] True and info["action_valid"] False. A float dtype fails at trace."""
    reset, step = fns
    keys = jax.random.split(jax.random.PRNGKey(4), 12)  # the shape `step` was compiled for
    state, _ = reset(keys)
    a = jnp.array([-1, 13, 100, -100, 2**31 - 1, -(2**31), 0, STOP, 1, 2, 3, 4], jnp.int32)
    new, obs, r, done, info = step(keys, state, a)
    bad = np.arange(12) < 6
    assert info["action_valid"].tolist() == (~bad).tolist()
    assert np.all(np.asarray(info["infeasible"])[bad])
    for x, y in ((new.q, state.q), (new.T_C_E_hat, state.T_C_E_hat), (new.T_R_E, state.T_R_E)):
        np.testing.assert_array_equal(np.asarray(x)[bad], np.asarray(y)[bad])
    assert np.all(np.asarray(r)[bad] == 0) and not np.any(np.asarray(done)[bad])
    assert not np.any(np.asarray(info["terminated"])[bad])
    assert np.all(np.asarray(new.n) == 1)
    assert not bool(info["infeasible"][6]) and bool(info["terminated"][7])  # +x moves, stop
    chex.assert_tree_all_finite(obs)
    with pytest.raises(ValueError, match="action: expected an integer scalar in .* dtype float"):
        jax.jit(env.step)(keys[0], jax.tree_util.tree_map(lambda x: x[0], state), 2.7)


def test_unusable_state_names_the_field_eagerly_and_flags_under_jit(env, fns):
    """Issue 12: a NaN in state.q said "Q: contains 1500 NaN" (the depth registration's
    points). Now a ValueError names state.q; under jit the step flags it with finite output."""
    reset, step = fns
    keys = jax.random.split(jax.random.PRNGKey(6), 12)  # the shape `step` was compiled for
    state, _ = reset(keys)
    s0 = jax.tree_util.tree_map(lambda x: x[0], state)
    for bad, match in (
        (s0.replace(q=s0.q.at[1].set(jnp.nan)), "state.q: contains 1 NaN"),
        (s0.replace(q=s0.q.at[0].set(5.0)), "state.q: joint_1 = 5.0000 rad is outside"),
        (s0.replace(T_R_E=s0.T_R_E.at[0, 3].set(jnp.inf)), "state.T_R_E: contains 1"),
        (s0.replace(add_0=jnp.float32(jnp.nan)), "state.add_0: is NaN"),
    ):
        with pytest.raises(ValueError, match=match):
            env.step(keys[0], bad, 0)
        with pytest.raises(ValueError, match=match.split(":")[0]):
            env.move(bad, 0)
    q = np.asarray(state.q).copy()
    q[0, 1], q[1, 0], q[2] = np.nan, 5.0, np.inf
    p6 = np.asarray(state.pose6_cmd).copy()
    p6[3, 2] = np.nan
    hat = np.asarray(state.T_C_E_hat).copy()
    hat[4, 0, 0] = np.nan
    bad = state.replace(q=jnp.asarray(q), pose6_cmd=jnp.asarray(p6), T_C_E_hat=jnp.asarray(hat))
    a = jnp.array([0, 1, 2, STOP, 3, 4, 5, 6, 7, 8, 9, 10], jnp.int32)
    new, obs, r, done, info = step(keys, bad, a)
    chex.assert_tree_all_finite((obs, r, new.q, new.pose6_cmd, new.T_R_E, new.T_C_E_hat))
    assert not np.any(np.asarray(info["valid"])[:5])
    # The usable rows step exactly as they do in a batch without the bad ones.
    ref = step(keys, state, a)
    for x, y in zip(
        jax.tree_util.tree_leaves((new, obs, r, done, info)), jax.tree_util.tree_leaves(ref)
    ):
        np.testing.assert_array_equal(np.asarray(x)[5:], np.asarray(y)[5:])
    assert info["infeasible"][:5].tolist() == [True, True, True, False, True]
    np.testing.assert_array_equal(np.asarray(new.q)[:5], np.broadcast_to(env.scene.q_home, (5, 6)))
    assert not np.any(np.asarray(new.est_valid)[:5]) and np.all(np.isinf(info["add"][:5]))
    assert float(r[3]) == -1.0  # a stop as the first action, as from a good state
