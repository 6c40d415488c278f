"""SAC-Discrete: losses against hand computations, replay buffer, config, and probe MDPs.

The probe environments (tiny pure-JAX MDPs with known optimal soft Q values) check the whole
training loop end to end: one-step reward, two-step credit assignment with discounting, and
bootstrapping through a time-limit truncation. Each compiles one ``train`` (a few seconds on
CPU, almost all of it XLA compile time) and trains for a fraction of a second.
"""

from __future__ import annotations

import functools
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from squeeze_jax.rl import sac
from squeeze_jax.rl.sac import losses, replay

# These tests are bound by XLA's CPU compile time (a probe trains in ~0.1 s after a compile of
# several seconds). LLVM -O0 halves the compile time; runtime and results are unaffected at the
# tolerances used here. The option applies to these jit calls only.
jit = functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})

# ---------------------------------------------------------------------------------------------
# Probe environments (the env API of squeeze_jax.rl.sac.train, single env, pure JAX)
# ---------------------------------------------------------------------------------------------


def _info(terminated, truncated):
    return {"terminated": jnp.bool_(terminated), "truncated": jnp.bool_(truncated)}


class OneStepEnv:
    """One state (obs [1]); action 0 pays +1, action 1 pays 0; every step terminates."""

    obs_dim = 1
    num_actions = 2

    def reset(self, key):
        return jnp.int32(0), jnp.ones((1,), jnp.float32)

    def step(self, key, state, action):
        reward = jnp.where(action == 0, 1.0, 0.0).astype(jnp.float32)
        return state, jnp.ones((1,), jnp.float32), reward, jnp.bool_(True), _info(True, False)


class TwoStepEnv:
    """obs one-hot of the step: [1, 0] at step 0, [0, 1] at step 1, [0, 0] once terminated.

    Step 0: any action, reward 0, go to step 1. Step 1: action 1 pays +1, action 0 pays 0,
    then terminate. The terminal observation [0, 0] is never acted on (the loop auto-resets
    to [1, 0]); the buffer must still store it as the true ``next_obs``.
    """

    obs_dim = 2
    num_actions = 2

    def reset(self, key):
        return jnp.int32(0), jnp.array([1.0, 0.0], jnp.float32)

    def step(self, key, t, action):
        terminated = t == 1
        reward = jnp.where(terminated & (action == 1), 1.0, 0.0).astype(jnp.float32)
        obs = jnp.where(terminated, jnp.zeros(2), jnp.array([0.0, 1.0])).astype(jnp.float32)
        return t + 1, obs, reward, terminated, _info(terminated, False)


class TruncationEnv:
    """One state (obs [1]), reward 1 per step, never terminates, truncated every ``T`` steps.

    The true soft value is ``(1 + gamma alpha H) / (1 - gamma)`` (10 at gamma 0.9, plus a
    small entropy bonus); treating the truncation as terminal would give at most
    ``1 + gamma = 1.9``.
    """

    obs_dim = 1
    num_actions = 2
    T = 2

    def reset(self, key):
        return jnp.int32(0), jnp.ones((1,), jnp.float32)

    def step(self, key, t, action):
        t = t + 1
        truncated = t >= self.T
        return t, jnp.ones((1,), jnp.float32), jnp.float32(1.0), truncated, _info(False, truncated)


PROBE_COMMON = dict(
    num_envs=4,
    chunk_steps=100,
    learning_starts=200,
    batch_size=64,
    buffer_size=2000,
    hidden=(32, 32),
    autotune_alpha=False,
    init_alpha=0.01,
    actor_lr=1e-3,
    critic_lr=1e-3,
)
PROBES = {
    "one_step": (OneStepEnv(), sac.SACConfig(total_env_steps=2000, **PROBE_COMMON)),
    "two_step": (
        TwoStepEnv(),
        sac.SACConfig(total_env_steps=4000, gamma=0.9, tau=0.05, **PROBE_COMMON),
    ),
    "truncation": (
        TruncationEnv(),
        sac.SACConfig(
            total_env_steps=4000,
            gamma=0.9,
            tau=0.1,
            updates_per_step=2,
            **{**PROBE_COMMON, "critic_lr": 3e-3},
        ),
    ),
}


EPISODE_STATS = {  # user statistics summed over finished episodes, as metrics "ep_<name>"
    "truncation": lambda info: {
        "truncated": info["truncated"].astype(jnp.float32),
        "terminated": info["terminated"].astype(jnp.float32),
    }
}


@pytest.fixture(scope="module")
def probe():
    """Compile each probe's ``train`` once per module; cache (fns, jitted train, result)."""
    cache = {}

    def get(name):
        if name not in cache:
            env, config = PROBES[name]
            fns = sac.make_train(config, env, episode_stats=EPISODE_STATS.get(name))
            train = jit(fns.train)
            cache[name] = (fns, train, train(jax.random.PRNGKey(0)))
        return cache[name]

    return get


def _q(fns, state, obs):
    return np.asarray(fns.networks.q_apply(state.params.q, jnp.asarray(obs, jnp.float32)))


# ---------------------------------------------------------------------------------------------
# Losses against hand computations (2 states, 3 actions)
# ---------------------------------------------------------------------------------------------

LOGITS = np.array([[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]], np.float32)
NEXT_LOGITS = np.array([[2.0, 0.0, -1.0], [0.5, -0.5, 0.0]], np.float32)
Q = np.array(  # online critics at s: (2 critics, 2 states, 3 actions)
    [[[1.0, 2.0, 3.0], [0.0, -1.0, 0.5]], [[1.5, 1.5, 2.5], [0.2, -2.0, 0.4]]], np.float32
)
Q_TARG_NEXT = np.array(  # target critics at s'
    [[[2.0, 0.0, 1.0], [1.0, 1.0, 1.0]], [[1.0, 0.5, 1.5], [3.0, 0.0, 2.0]]], np.float32
)
ACTIONS = np.array([2, 0], np.int32)
REWARD = np.array([1.0, -1.0], np.float32)
TERMINATED = np.array([False, True])
ALPHA, GAMMA, H_TARGET = 0.5, 0.9, 0.7


def _softmax(z):
    e = np.exp(z - z.max())
    return e / e.sum()


def _expected():
    """The three losses written out state by state, action by action, in float64 numpy."""
    y = np.zeros(2)
    for b in range(2):
        pi = _softmax(NEXT_LOGITS[b].astype(np.float64))
        v = sum(
            pi[a] * (min(Q_TARG_NEXT[0, b, a], Q_TARG_NEXT[1, b, a]) - ALPHA * np.log(pi[a]))
            for a in range(3)
        )
        y[b] = REWARD[b] + GAMMA * (1.0 - TERMINATED[b]) * v
    sq = [0.5 * (Q[j, b, ACTIONS[b]] - y[b]) ** 2 for j in range(2) for b in range(2)]
    critic = sum(sq) / 4
    pol, temp, ent = 0.0, 0.0, 0.0
    for b in range(2):
        pi = _softmax(LOGITS[b].astype(np.float64))
        pol += sum(pi[a] * (ALPHA * np.log(pi[a]) - min(Q[0, b, a], Q[1, b, a])) for a in range(3))
        h = -sum(pi[a] * np.log(pi[a]) for a in range(3))
        ent += h
        temp += -math.log(ALPHA) * -(h - H_TARGET)  # -log_alpha * sum_a pi (log pi + H_target)
    return {"y": y, "critic": critic, "policy": pol / 2, "temperature": temp / 2, "entropy": ent}


def _all_losses():
    y = losses.critic_target(REWARD, TERMINATED, NEXT_LOGITS, Q_TARG_NEXT, ALPHA, GAMMA)
    return {
        "y": y,
        "critic": losses.critic_loss(Q, ACTIONS, y),
        "policy": losses.policy_loss(LOGITS, Q, ALPHA),
        "temperature": losses.temperature_loss(jnp.log(ALPHA), LOGITS, H_TARGET),
        "entropy": jnp.sum(losses.entropy(LOGITS)),
    }


@pytest.mark.parametrize("use_jit", [False, True], ids=["eager", "jit"])
def test_losses_match_hand_computation(use_jit):
    got = jax.jit(_all_losses)() if use_jit else _all_losses()
    want = _expected()
    chex.assert_shape(got["y"], (2,))
    for k in ("critic", "policy", "temperature", "entropy"):
        chex.assert_shape(got[k], ())
    for k, v in want.items():
        np.testing.assert_allclose(np.asarray(got[k]), v, rtol=1e-5, atol=1e-6, err_msg=k)
    # Terminal state: the target is the reward alone.
    assert float(got["y"][1]) == pytest.approx(-1.0)


def test_loss_gradients_are_stopped_where_documented():
    # Target: no gradient into the target critics or next-state logits.
    g_q, g_l = jax.grad(
        lambda q, lg: jnp.sum(losses.critic_target(REWARD, TERMINATED, lg, q, ALPHA, GAMMA)),
        argnums=(0, 1),
    )(Q_TARG_NEXT, NEXT_LOGITS)
    np.testing.assert_array_equal(g_q, 0.0)
    np.testing.assert_array_equal(g_l, 0.0)
    # Policy loss: no gradient into Q or alpha, a non-zero one into the logits.
    g_q, g_a, g_l = jax.grad(losses.policy_loss, argnums=(1, 2, 0))(LOGITS, Q, ALPHA)
    np.testing.assert_array_equal(g_q, 0.0)
    assert float(g_a) == 0.0
    assert np.abs(np.asarray(g_l)).sum() > 0
    # Critic loss gradient w.r.t. Q(s, a) is (Q - y) / (2 B) at the taken actions only.
    y = losses.critic_target(REWARD, TERMINATED, NEXT_LOGITS, Q_TARG_NEXT, ALPHA, GAMMA)
    g = np.asarray(jax.grad(losses.critic_loss)(jnp.asarray(Q), ACTIONS, y))
    want = np.zeros_like(Q)
    for j in range(2):
        for b in range(2):
            want[j, b, ACTIONS[b]] = (Q[j, b, ACTIONS[b]] - float(y[b])) / 4
    np.testing.assert_allclose(g, want, rtol=1e-5, atol=1e-7)


def test_temperature_loss_sign_convention():
    """d loss / d log_alpha = mean entropy - target: descent lowers alpha above the target."""
    h = float(jnp.mean(losses.entropy(LOGITS)))
    for target in (h - 0.3, h + 0.3):
        g = float(jax.grad(losses.temperature_loss)(jnp.float32(0.1), LOGITS, target))
        assert g == pytest.approx(h - target, rel=1e-5)
    # No gradient into the policy logits.
    g_l = jax.grad(losses.temperature_loss, argnums=1)(jnp.float32(0.1), LOGITS, 0.5)
    np.testing.assert_array_equal(g_l, 0.0)


def test_losses_finite_for_saturated_policy():
    logits = jnp.array([[0.0, -1e4, -1e4], [1e4, 0.0, 0.0]])
    q = jnp.zeros((2, 2, 3))
    vals = [
        losses.entropy(logits),
        losses.soft_state_value(logits, q[0], 0.2),
        losses.policy_loss(logits, q, 0.2),
        losses.temperature_loss(0.0, logits, 1.0),
        jax.grad(losses.policy_loss)(logits, q, 0.2),
    ]
    for v in vals:
        assert np.all(np.isfinite(np.asarray(v)))
    np.testing.assert_allclose(losses.entropy(logits), 0.0, atol=1e-6)
    np.testing.assert_allclose(losses.entropy(jnp.zeros((4, 13))), math.log(13), rtol=1e-6)


def test_polyak_update():
    target = {"w": jnp.zeros(3), "b": jnp.full((2,), 4.0)}
    online = {"w": jnp.ones(3), "b": jnp.zeros(2)}
    new = losses.polyak_update(target, online, 0.25)
    np.testing.assert_allclose(new["w"], 0.25)
    np.testing.assert_allclose(new["b"], 3.0)
    chex.assert_trees_all_equal(losses.polyak_update(target, online, 1.0), online)


# ---------------------------------------------------------------------------------------------
# Networks
# ---------------------------------------------------------------------------------------------


def test_network_shapes_and_independent_critics():
    nets = sac.make_networks(13, 13, hidden=(16, 8))

    @jit
    def forward(key, obs):
        params = nets.init(key)
        q_single = nets.q_apply(params.q, obs[0])  # unbatched obs
        return params, nets.policy_apply(params.policy, obs), nets.q_apply(params.q, obs), q_single

    params, logits, q, q_single = forward(jax.random.PRNGKey(0), jnp.ones((5, 13)))
    chex.assert_shape(logits, (5, 13))
    chex.assert_shape(q, (2, 5, 13))
    chex.assert_shape(q_single, (2, 13))
    assert not np.allclose(q[0], q[1])  # the two critics are initialised independently
    kernels = [x.shape for x in jax.tree_util.tree_leaves(params.q)]
    assert all(s[0] == 2 for s in kernels)
    a = sac.select_action(logits, jax.random.PRNGKey(1), deterministic=True)
    np.testing.assert_array_equal(a, np.argmax(np.asarray(logits), axis=-1))
    assert a.dtype == jnp.int32
    with pytest.raises(ValueError, match="num_actions"):
        sac.make_networks(13, 1)


def test_select_action_samples_from_softmax():
    logits = jnp.log(jnp.array([0.7, 0.2, 0.1]))
    a = sac.select_action(jnp.broadcast_to(logits, (20000, 3)), jax.random.PRNGKey(0))
    freq = np.bincount(np.asarray(a), minlength=3) / a.shape[0]
    np.testing.assert_allclose(freq, [0.7, 0.2, 0.1], atol=0.015)


# ---------------------------------------------------------------------------------------------
# Replay buffer
# ---------------------------------------------------------------------------------------------


def _transitions(start, n, obs_dim=3):
    r = jnp.arange(start, start + n, dtype=jnp.float32)
    return replay.Transition(
        obs=jnp.tile(r[:, None], (1, obs_dim)),
        action=jnp.arange(n, dtype=jnp.int32) % 2,
        reward=r,
        next_obs=jnp.tile(r[:, None] + 0.5, (1, obs_dim)),
        terminated=r % 3 == 0,
    )


def test_replay_add_sample_shapes():
    buf = replay.init(10, 3)
    assert buf.capacity == 10 and int(buf.size) == 0
    buf = replay.add_batch(buf, _transitions(0, 4))
    assert int(buf.size) == 4 and int(buf.insert_pos) == 4
    batch = replay.sample(buf, jax.random.PRNGKey(0), 7)
    chex.assert_shape([batch.obs, batch.next_obs], (7, 3))
    chex.assert_shape([batch.action, batch.reward, batch.terminated], (7,))
    assert batch.action.dtype == jnp.int32 and batch.terminated.dtype == jnp.bool_
    # Fields stay aligned: each sampled row is one stored transition.
    np.testing.assert_array_equal(batch.obs[:, 0], batch.reward)
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.reward + 0.5)


def test_replay_wraps_around_at_capacity():
    add = jit(replay.add_batch)
    buf = replay.init(10, 3)
    for start in (0, 4, 8):  # 12 transitions into 10 slots
        buf = add(buf, _transitions(start, 4))
    assert int(buf.size) == 10 and int(buf.insert_pos) == 2
    want = [10, 11, 2, 3, 4, 5, 6, 7, 8, 9]  # 0 and 1 overwritten by 10 and 11
    np.testing.assert_array_equal(buf.data.reward, want)
    with pytest.raises(ValueError, match="capacity"):
        replay.add_batch(buf, _transitions(0, 11))


def test_replay_samples_only_filled_slots():
    buf = replay.add_batch(replay.init(100, 3), _transitions(1, 3))  # rewards 1, 2, 3
    sample = jit(replay.sample, static_argnums=2)
    r = np.asarray(sample(buf, jax.random.PRNGKey(0), 3000).reward)
    assert set(np.unique(r)) == {1.0, 2.0, 3.0}
    np.testing.assert_allclose(np.bincount(r.astype(int))[1:] / r.size, 1 / 3, atol=0.04)


# ---------------------------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------------------------


def test_config_defaults():
    c = sac.SACConfig().validate()
    assert (c.hidden, c.batch_size, c.buffer_size, c.total_env_steps) == (
        (256, 256),
        128,
        100_000,
        20_000,
    )
    assert (c.actor_lr, c.critic_lr, c.alpha_lr, c.gamma, c.tau, c.critic_grad_clip) == (
        5e-4,
        5e-4,
        5e-4,
        0.99,
        0.01,
        1.0,
    )
    assert c.resolved_target_entropy(13) == pytest.approx(0.5 * math.log(13))
    assert sac.SACConfig(target_entropy=-13.0).resolved_target_entropy(13) == -13.0
    assert c.num_chunks == 10  # 20 000 / (8 envs * 250 steps)
    assert sac.SACConfig(total_env_steps=2001).num_chunks == 2
    hash(sac.SACConfig(hidden=[64, 64]))  # lists are normalised to tuples


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(total_env_steps=0), "total_env_steps"),
        (dict(total_env_steps=-5), "total_env_steps"),
        (dict(total_env_steps=2e4), "integer"),
        (dict(num_envs=0), "num_envs"),
        (dict(chunk_steps=0), "chunk_steps"),
        (dict(learning_starts=-1), "learning_starts"),
        (dict(updates_per_step=0), "updates_per_step"),
        (dict(update_every=0), "update_every"),
        (dict(batch_size=0), "batch_size"),
        (dict(batch_size=256, buffer_size=128), "batch_size .* buffer_size"),
        (dict(num_envs=64, buffer_size=32, batch_size=8), "num_envs .* buffer_size"),
        (dict(actor_lr=0.0), "actor_lr"),
        (dict(critic_lr=-1e-3), "critic_lr"),
        (dict(alpha_lr=float("nan")), "alpha_lr"),
        (dict(gamma=0.0), "gamma"),
        (dict(gamma=1.5), "gamma"),
        (dict(tau=0.0), "tau"),
        (dict(tau=1.01), "tau"),
        (dict(init_alpha=0.0), "init_alpha"),
        (dict(critic_grad_clip=0.0), "critic_grad_clip"),
        (dict(hidden=(32, 0)), "hidden"),
        (dict(target_entropy=float("inf")), "target_entropy"),
        (dict(target_entropy_scale=1.5), "target_entropy_scale"),
    ],
)
def test_config_validation_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        sac.SACConfig(**kwargs).validate()


def test_make_train_rejects_unreachable_high_entropy_target():
    with pytest.raises(ValueError, match="maximum entropy"):
        sac.make_train(sac.SACConfig(target_entropy=1.0), OneStepEnv())  # log 2 = 0.69
    with pytest.raises(ValueError, match="batch_size"):
        sac.make_train(sac.SACConfig(batch_size=10, buffer_size=5), OneStepEnv())


# ---------------------------------------------------------------------------------------------
# Probe MDPs: the training loop learns the known soft Q values
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_probe_one_step(probe):
    fns, _, (state, metrics) = probe("one_step")
    q = _q(fns, state, [[1.0]])  # (2 critics, 1, 2 actions)
    np.testing.assert_allclose(q[:, 0, 0], 1.0, atol=0.05)
    np.testing.assert_allclose(q[:, 0, 1], 0.0, atol=0.05)
    a = fns.act(state.params.policy, jnp.ones((1,)), jax.random.PRNGKey(0), deterministic=True)
    assert int(a) == 0
    # Every step ends an episode: 4 envs x 100 steps per chunk, length 1.
    np.testing.assert_array_equal(metrics["episodes"], 400)
    np.testing.assert_allclose(metrics["mean_episode_length"], 1.0)
    assert float(metrics["mean_episode_return"][-1]) > 0.95  # policy acts greedily-ish
    np.testing.assert_allclose(metrics["alpha"], 0.01, rtol=1e-6)  # autotune off


@pytest.mark.slow
def test_probe_two_step(probe):
    fns, _, (state, _) = probe("two_step")
    gamma = PROBES["two_step"][1].gamma
    q = _q(fns, state, [[1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(q[:, 1, 1], 1.0, atol=0.05)  # step 1, action 1
    np.testing.assert_allclose(q[:, 1, 0], 0.0, atol=0.05)
    # Soft value of step 1 with alpha 0.01 is 1 + alpha H ~ 1 (H <= log 2): Q(step 0) ~ gamma.
    np.testing.assert_allclose(q[:, 0, :], gamma, atol=0.05)
    a = fns.act(state.params.policy, jnp.array([0.0, 1.0]), jax.random.PRNGKey(0), True)
    assert int(a) == 1
    # The buffer holds the true next observation (terminal [0, 0], not the reset [1, 0]),
    # terminated only at step 1, and never an observation after termination.
    data, n = state.buffer.data, int(state.buffer.size)
    obs, next_obs, term = (np.asarray(x)[:n] for x in (data.obs, data.next_obs, data.terminated))
    at1 = obs[:, 1] == 1.0
    assert at1.any() and (~at1).any()
    np.testing.assert_array_equal(next_obs[at1], 0.0)
    np.testing.assert_array_equal(next_obs[~at1], [[0.0, 1.0]] * int((~at1).sum()))
    np.testing.assert_array_equal(term, at1)
    assert np.all(obs.sum(axis=1) == 1.0)


@pytest.mark.slow
def test_probe_truncation_bootstraps(probe):
    fns, _, (state, metrics) = probe("truncation")
    gamma, alpha = PROBES["truncation"][1].gamma, PROBES["truncation"][1].init_alpha
    q = _q(fns, state, [[1.0]])
    soft_value = (1.0 + gamma * alpha * math.log(2)) / (1.0 - gamma)  # 10.06 at H = log 2
    truncated_as_terminal = 1.0 + gamma  # 1.9
    np.testing.assert_allclose(q, soft_value, atol=0.3)
    assert q.min() > 3 * truncated_as_terminal
    np.testing.assert_allclose(metrics["mean_episode_length"], TruncationEnv.T)
    np.testing.assert_allclose(metrics["mean_episode_return"], TruncationEnv.T)
    assert not np.asarray(state.buffer.data.terminated).any()  # truncation is not termination
    # Every finished episode was truncated, none terminated (episode_stats metrics).
    np.testing.assert_array_equal(metrics["ep_truncated"], metrics["episodes"])
    np.testing.assert_array_equal(metrics["ep_terminated"], 0.0)
    np.testing.assert_array_equal(metrics["episodes"], 4 * 100 // TruncationEnv.T)


# ---------------------------------------------------------------------------------------------
# Determinism, seeds, shapes and retracing
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_same_seed_gives_bit_identical_params(probe):
    _, train, (state, metrics) = probe("one_step")
    state2, metrics2 = train(jax.random.PRNGKey(0))
    chex.assert_trees_all_equal_structs(state.params, state2.params)
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(state2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for k in metrics:
        np.testing.assert_array_equal(metrics[k], metrics2[k])


@pytest.mark.slow
def test_vmap_over_seeds(probe):
    fns, _, _ = probe("one_step")
    keys = jax.random.split(jax.random.PRNGKey(42), 2)
    state, metrics = jit(jax.vmap(fns.train))(keys)
    num_chunks = fns.config.num_chunks
    for k in sac.METRIC_KEYS:
        chex.assert_shape(metrics[k], (2, num_chunks))
    leaves = jax.tree_util.tree_leaves(state.params)
    assert all(x.shape[0] == 2 for x in leaves)
    assert any(not np.array_equal(x[0], x[1]) for x in leaves)
    # Both seeds learn the one-step values.
    q = jax.vmap(fns.networks.q_apply, in_axes=(0, None))(state.params.q, jnp.ones((1, 1)))
    np.testing.assert_allclose(q[..., 0], 1.0, atol=0.05)
    np.testing.assert_allclose(q[..., 1], 0.0, atol=0.05)


class NeverEndsEnv:
    """One state, reward 1 per step, no episode ever ends."""

    obs_dim = 1
    num_actions = 3

    def reset(self, key):
        return jnp.int32(0), jnp.ones((1,), jnp.float32)

    def step(self, key, t, action):
        return (
            t + 1,
            jnp.ones((1,), jnp.float32),
            jnp.float32(1.0),
            jnp.bool_(False),
            _info(False, False),
        )


@pytest.mark.slow
def test_run_chunk_no_retrace_counters_and_nan_free_metrics():
    """Three ``run_chunk`` calls trace once; the first chunk (warm-up, no finished episode,
    no update) reports zeros rather than NaN; update gating follows ``learning_starts``."""
    cfg = sac.SACConfig(
        total_env_steps=48,
        num_envs=2,
        chunk_steps=8,
        learning_starts=20,
        batch_size=4,
        buffer_size=64,
        hidden=(8,),
    )
    fns = sac.make_train(cfg, NeverEndsEnv())
    state = jit(fns.init)(jax.random.PRNGKey(0))
    chex.assert_shape(state.obs, (cfg.num_envs, 1))
    chex.assert_shape([state.episode_return, state.episode_length], (cfg.num_envs,))
    chex.assert_shape([state.buffer.data.obs, state.buffer.data.next_obs], (cfg.buffer_size, 1))
    chex.assert_shape([state.env_steps, state.updates, state.log_alpha], ())

    chex.clear_trace_counter()
    run_chunk = jit(chex.assert_max_traces(fns.run_chunk, n=1))
    chunks = []
    for _ in range(3):
        state, metrics = run_chunk(state)
        chunks.append(metrics)
    chex.clear_trace_counter()

    for metrics in chunks:
        assert set(metrics) == set(sac.METRIC_KEYS)
        for k in sac.METRIC_KEYS:
            chex.assert_shape(metrics[k], ())
            assert np.isfinite(float(metrics[k])), k
        assert int(metrics["episodes"]) == 0
        assert float(metrics["mean_episode_return"]) == 0.0
    first = chunks[0]
    assert int(first["num_updates"]) == 0 and float(first["critic_loss"]) == 0.0
    assert float(first["alpha"]) == pytest.approx(cfg.init_alpha)
    # Updates on every vectorised step with env_steps >= 20: 20, 22, ..., 32, then 34..48.
    assert [int(m["num_updates"]) for m in chunks] == [0, 7, 8]
    assert [int(m["env_steps"]) for m in chunks] == [16, 32, 48]
    assert int(state.updates) == 15
    np.testing.assert_allclose(state.episode_return, 24.0)  # 24 steps of reward 1 per env
    np.testing.assert_array_equal(state.episode_length, 24)
    assert int(state.buffer.size) == 48
