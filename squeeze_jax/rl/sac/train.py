"""SAC-Discrete training loop (Christodoulou 2019) in the PureJaxRL style.

``make_train(config, env)`` returns pure functions; the whole run is::

    train(key) = scan(run_chunk, init(key), length=num_chunks)
    run_chunk(state) = scan(env_step, state, length=config.chunk_steps)
    env_step: act -> vmap(env.step) -> add to replay -> auto-reset -> [cond] gradient update(s)

so ``jax.jit(train)`` compiles the entire training run and ``jax.vmap(train)`` over a batch of
keys trains several seeds at once. For host-side logging call ``jax.jit(run_chunk)`` in a
Python loop instead; each call advances ``chunk_steps`` vectorised environment steps and
returns that chunk's metrics.

The environment API (single env; the loop vmaps it over ``num_envs``)::

    env.reset(key) -> (env_state, obs)
    env.step(key, env_state, action) -> (env_state, obs, reward, done, info)
    env.obs_dim, env.num_actions   # ints; info["terminated"], info["truncated"] bools

The replay buffer stores the *true* next observation (the one ``step`` returned, before the
loop auto-resets a done env) and ``info["terminated"]`` as the bootstrap mask, so a time-limit
truncation still bootstraps from ``V(s')``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from squeeze_jax.rl.sac import losses, replay
from squeeze_jax.rl.sac.config import SACConfig
from squeeze_jax.rl.sac.networks import SACNetworks, make_networks, select_action

__all__ = ["SACParams", "TrainingState", "SACTrain", "make_train", "METRIC_KEYS"]

METRIC_KEYS = (
    "episodes",
    "episode_return_sum",
    "mean_episode_return",
    "mean_episode_length",
    "num_updates",
    "critic_loss",
    "policy_loss",
    "alpha_loss",
    "q_mean",
    "alpha",
    "entropy",
    "env_steps",
    "updates",
)


@struct.dataclass
class SACParams:
    """Network parameters: policy, online twin critics and their Polyak target."""

    policy: Any
    q: Any
    q_target: Any


@struct.dataclass
class TrainingState:
    """Everything that changes during training (a pytree; vmappable over seeds).

    Episode statistics: ``episode_return`` / ``episode_length`` are the running sums of each
    env's current episode; ``finished_*`` accumulate over the episodes that ended since the
    start of the current chunk (``run_chunk`` zeroes them on entry), ``finished_stats`` the
    optional user statistics of ``make_train(..., episode_stats=...)``.
    """

    params: SACParams
    policy_opt_state: optax.OptState
    q_opt_state: optax.OptState
    log_alpha: jax.Array
    alpha_opt_state: optax.OptState
    buffer: replay.ReplayBuffer
    env_state: Any
    obs: jax.Array  # (num_envs, obs_dim)
    key: jax.Array
    env_steps: jax.Array  # int32, transitions so far (over all envs)
    updates: jax.Array  # int32, gradient updates so far
    episode_return: jax.Array  # (num_envs,) float32
    episode_length: jax.Array  # (num_envs,) int32
    finished_episodes: jax.Array  # int32
    finished_return_sum: jax.Array  # float32
    finished_length_sum: jax.Array  # float32
    finished_stats: dict  # {name: float32 scalar}, sums of ``episode_stats`` (may be empty)


class SACTrain(NamedTuple):
    """The pure functions returned by :func:`make_train`.

    Attributes:
      init: ``key -> TrainingState``.
      run_chunk: ``TrainingState -> (TrainingState, metrics)``, ``config.chunk_steps``
        vectorised env steps in one ``lax.scan``; ``metrics`` has the keys ``METRIC_KEYS``
        (plus ``"ep_<name>"`` per ``episode_stats`` entry).
      train: ``key -> (TrainingState, metrics)``; init + scan of ``run_chunk`` over
        ``config.num_chunks`` chunks, metrics stacked along a leading chunk axis.
      act: ``(policy_params, obs, key, deterministic=False) -> action`` (int32).
      update: ``TrainingState -> (TrainingState, metrics)``, one round of
        ``updates_per_step`` gradient updates on replay samples, unconditionally (for
        benchmarks and custom loops).
      networks: the :class:`~squeeze_jax.rl.sac.networks.SACNetworks`.
      config: the validated config.
      target_entropy: the resolved entropy target (nats).
    """

    init: Callable
    run_chunk: Callable
    train: Callable
    act: Callable
    update: Callable
    networks: SACNetworks
    config: SACConfig
    target_entropy: float


def _mask_tree(mask, on_true, on_false):
    """``where(mask, on_true, on_false)`` leaf-wise, ``mask`` over the leading (env) axis."""

    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim))
        return jnp.where(m, a, b)

    return jax.tree_util.tree_map(pick, on_true, on_false)


def make_train(
    config: SACConfig,
    env,
    episode_stats: Callable[[dict], dict[str, jax.Array]] | None = None,
) -> SACTrain:
    """Build the SAC-Discrete training functions for ``env`` (see the module docstring).

    Args:
      config: hyper-parameters; validated here.
      env: an environment with the API of the module docstring.
      episode_stats: optional ``info -> {name: value}`` evaluated on the (batched) ``info`` of
        every vectorised step, values of shape ``(num_envs,)``. For the envs whose episode
        ends at that step, the values are summed over the chunk and reported as metric
        ``"ep_<name>"`` (divide by ``"episodes"`` for a per-episode mean). E.g. the stop rate
        ``lambda info: {"stopped": info["terminated"].astype(jnp.float32)}``.
    """
    config.validate()
    obs_dim, num_actions = int(env.obs_dim), int(env.num_actions)
    if num_actions < 2:
        raise ValueError(f"env.num_actions must be >= 2, got {num_actions}")
    target_entropy = config.resolved_target_entropy(num_actions)
    if target_entropy > math.log(num_actions):
        raise ValueError(
            f"target_entropy {target_entropy:.3f} exceeds the maximum entropy log({num_actions})"
            f" = {math.log(num_actions):.3f}; alpha would grow without bound"
        )
    nets = make_networks(obs_dim, num_actions, config.hidden)
    n_envs = config.num_envs

    actor_opt = optax.adam(config.actor_lr)
    critic_opt = optax.adam(config.critic_lr)
    if config.critic_grad_clip is not None:
        critic_opt = optax.chain(optax.clip_by_global_norm(config.critic_grad_clip), critic_opt)
    alpha_opt = optax.adam(config.alpha_lr)

    v_reset = jax.vmap(env.reset)
    v_step = jax.vmap(env.step)

    def act(policy_params, obs, key, deterministic=False):
        """Action(s) for ``obs`` (``(..., obs_dim)``): a sample of pi, or its argmax."""
        return select_action(nets.policy_apply(policy_params, obs), key, deterministic)

    def zero_stats():
        """Zeros shaped like the sums of ``episode_stats`` (its output traced, not computed)."""
        if episode_stats is None:
            return {}

        def stats_of_a_step():
            keys = jax.random.split(jax.random.PRNGKey(0), n_envs)
            env_state, _ = v_reset(keys)
            info = v_step(keys, env_state, jnp.zeros((n_envs,), jnp.int32))[4]
            return episode_stats(info)

        return {k: jnp.float32(0.0) for k in jax.eval_shape(stats_of_a_step)}

    def init(key) -> TrainingState:
        k_net, k_env, k_run = jax.random.split(key, 3)
        net_params = nets.init(k_net)
        params = SACParams(policy=net_params.policy, q=net_params.q, q_target=net_params.q)
        log_alpha = jnp.asarray(math.log(config.init_alpha), jnp.float32)
        env_state, obs = v_reset(jax.random.split(k_env, n_envs))
        return TrainingState(
            params=params,
            policy_opt_state=actor_opt.init(params.policy),
            q_opt_state=critic_opt.init(params.q),
            log_alpha=log_alpha,
            alpha_opt_state=alpha_opt.init(log_alpha),
            buffer=replay.init(config.buffer_size, obs_dim),
            env_state=env_state,
            obs=jnp.asarray(obs, jnp.float32),
            key=k_run,
            env_steps=jnp.int32(0),
            updates=jnp.int32(0),
            episode_return=jnp.zeros((n_envs,), jnp.float32),
            episode_length=jnp.zeros((n_envs,), jnp.int32),
            finished_episodes=jnp.int32(0),
            finished_return_sum=jnp.float32(0.0),
            finished_length_sum=jnp.float32(0.0),
            finished_stats=zero_stats(),
        )

    # ---- learner -------------------------------------------------------------------------

    def sgd_step(buffer, carry, key):
        """One SAC-Discrete update: critics, policy and temperature, then Polyak targets.

        The three losses use the parameters and the temperature from *before* this update
        (simultaneous updates, as in Haarnoja et al.'s reference code and Brax).
        """
        params, pi_opt_state, q_opt_state, log_alpha, alpha_opt_state = carry
        batch = replay.sample(buffer, key, config.batch_size)
        alpha = jnp.exp(log_alpha)

        next_logits = nets.policy_apply(params.policy, batch.next_obs)
        next_q_target = nets.q_apply(params.q_target, batch.next_obs)
        y = losses.critic_target(
            batch.reward, batch.terminated, next_logits, next_q_target, alpha, config.gamma
        )

        def q_loss_fn(q_params):
            q = nets.q_apply(q_params, batch.obs)
            return losses.critic_loss(q, batch.action, y), q

        (c_loss, q_all), q_grads = jax.value_and_grad(q_loss_fn, has_aux=True)(params.q)
        q_upd, q_opt_state = critic_opt.update(q_grads, q_opt_state, params.q)
        q_params = optax.apply_updates(params.q, q_upd)

        def pi_loss_fn(policy_params):
            logits = nets.policy_apply(policy_params, batch.obs)
            return losses.policy_loss(logits, q_all, alpha), logits

        (p_loss, logits), pi_grads = jax.value_and_grad(pi_loss_fn, has_aux=True)(params.policy)
        pi_upd, pi_opt_state = actor_opt.update(pi_grads, pi_opt_state, params.policy)
        policy_params = optax.apply_updates(params.policy, pi_upd)

        a_loss, a_grad = jax.value_and_grad(losses.temperature_loss)(
            log_alpha, jax.lax.stop_gradient(logits), target_entropy
        )
        if config.autotune_alpha:
            a_upd, alpha_opt_state = alpha_opt.update(a_grad, alpha_opt_state, log_alpha)
            log_alpha = optax.apply_updates(log_alpha, a_upd)

        params = SACParams(
            policy=policy_params,
            q=q_params,
            q_target=losses.polyak_update(params.q_target, q_params, config.tau),
        )
        q_taken = jnp.take_along_axis(q_all, batch.action[None, :, None], axis=-1)
        metrics = {
            "critic_loss": c_loss,
            "policy_loss": p_loss,
            "alpha_loss": a_loss,
            "q_mean": jnp.mean(q_taken),
        }
        return (params, pi_opt_state, q_opt_state, log_alpha, alpha_opt_state), metrics

    def update(state: TrainingState):
        keys = jax.random.split(state.key, config.updates_per_step + 1)
        carry = (
            state.params,
            state.policy_opt_state,
            state.q_opt_state,
            state.log_alpha,
            state.alpha_opt_state,
        )
        carry, metrics = jax.lax.scan(
            functools.partial(sgd_step, state.buffer),
            carry,
            keys[1:],
        )
        params, pi_os, q_os, log_alpha, alpha_os = carry
        state = state.replace(
            params=params,
            policy_opt_state=pi_os,
            q_opt_state=q_os,
            log_alpha=log_alpha,
            alpha_opt_state=alpha_os,
            key=keys[0],
            updates=state.updates + config.updates_per_step,
        )
        return state, jax.tree_util.tree_map(jnp.mean, metrics)

    def no_update(state: TrainingState):
        zeros = {k: jnp.float32(0.0) for k in ("critic_loss", "policy_loss", "alpha_loss")}
        return state, {**zeros, "q_mean": jnp.float32(0.0)}

    # ---- actor / environment -------------------------------------------------------------

    def env_step(state: TrainingState, _):
        key, k_act, k_envs = jax.random.split(state.key, 3)
        step_keys, reset_keys = jax.random.split(k_envs, (2, n_envs))
        logits = nets.policy_apply(state.params.policy, state.obs)
        # Warm-up: uniform random actions, i.e. sampling from all-zero logits.
        warmup = state.env_steps < config.learning_starts
        action = select_action(jnp.where(warmup, 0.0, logits), k_act)

        env_state, next_obs, reward, done, info = v_step(step_keys, state.env_state, action)
        next_obs = jnp.asarray(next_obs, jnp.float32)
        reward = jnp.asarray(reward, jnp.float32)
        done = jnp.asarray(done, jnp.bool_)
        buffer = replay.add_batch(
            state.buffer,
            replay.Transition(
                obs=state.obs,
                action=action,
                reward=reward,
                next_obs=next_obs,
                terminated=jnp.asarray(info["terminated"], jnp.bool_),
            ),
        )

        reset_state, reset_obs = v_reset(reset_keys)
        env_state = _mask_tree(done, reset_state, env_state)
        obs = jnp.where(done[:, None], jnp.asarray(reset_obs, jnp.float32), next_obs)

        ep_return = state.episode_return + reward
        ep_length = state.episode_length + 1
        env_steps = state.env_steps + n_envs
        state = state.replace(
            buffer=buffer,
            env_state=env_state,
            obs=obs,
            key=key,
            env_steps=env_steps,
            episode_return=jnp.where(done, 0.0, ep_return),
            episode_length=jnp.where(done, 0, ep_length),
            finished_episodes=state.finished_episodes + jnp.sum(done, dtype=jnp.int32),
            finished_return_sum=state.finished_return_sum + jnp.sum(jnp.where(done, ep_return, 0)),
            finished_length_sum=state.finished_length_sum
            + jnp.sum(jnp.where(done, ep_length, 0)).astype(jnp.float32),
        )
        if episode_stats is not None:
            stats = episode_stats(info)
            state = state.replace(
                finished_stats={
                    k: v + jnp.sum(jnp.where(done, stats[k], 0.0)).astype(jnp.float32)
                    for k, v in state.finished_stats.items()
                }
            )

        vec_step = env_steps // n_envs
        do_update = (
            (env_steps >= config.learning_starts)
            & (buffer.size >= config.batch_size)
            & (vec_step % config.update_every == 0)
        )
        state, upd_metrics = jax.lax.cond(do_update, update, no_update, state)
        step_metrics = {
            **upd_metrics,
            "did_update": do_update,
            "entropy": jnp.mean(losses.entropy(logits)),
        }
        return state, step_metrics

    def run_chunk(state: TrainingState):
        state = state.replace(
            finished_episodes=jnp.int32(0),
            finished_return_sum=jnp.float32(0.0),
            finished_length_sum=jnp.float32(0.0),
            finished_stats=jax.tree_util.tree_map(jnp.zeros_like, state.finished_stats),
        )
        state, m = jax.lax.scan(env_step, state, None, length=config.chunk_steps)
        n_rounds = jnp.sum(m["did_update"], dtype=jnp.int32)
        w = m["did_update"].astype(jnp.float32)
        denom = jnp.maximum(n_rounds, 1).astype(jnp.float32)
        n_eps = state.finished_episodes
        eps_denom = jnp.maximum(n_eps, 1).astype(jnp.float32)
        metrics = {
            "episodes": n_eps,
            "episode_return_sum": state.finished_return_sum,
            "mean_episode_return": state.finished_return_sum / eps_denom,
            "mean_episode_length": state.finished_length_sum / eps_denom,
            "num_updates": n_rounds * config.updates_per_step,
            **{
                k: jnp.sum(w * m[k]) / denom
                for k in ("critic_loss", "policy_loss", "alpha_loss", "q_mean")
            },
            "alpha": jnp.exp(state.log_alpha),
            "entropy": jnp.mean(m["entropy"]),
            "env_steps": state.env_steps,
            "updates": state.updates,
            **{f"ep_{k}": v for k, v in state.finished_stats.items()},
        }
        return state, metrics

    def train(key):
        state = init(key)
        return jax.lax.scan(lambda s, _: run_chunk(s), state, None, length=config.num_chunks)

    return SACTrain(
        init=init,
        run_chunk=run_chunk,
        train=train,
        act=act,
        update=update,
        networks=nets,
        config=config,
        target_entropy=target_entropy,
    )
