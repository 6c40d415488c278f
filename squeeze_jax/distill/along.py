"""Samples along an agent's own trajectories (DAgger-style distillation).

A surrogate fitted to poses spread over the data-generation ranges is smooth at the scale
of their spacing (centimetres, ~15°), while the agent acts at the scale of one move
(2 mm, 1-2°) and goes where the surrogate says the error is low, which is where the
surrogate is most likely wrong (model exploitation). Ross, Gordon & Bagnell's DAgger
(AISTATS 2011) answers the same problem for imitation: collect data in the states the
learned policy visits, aggregate, refit. Here: roll the agent out on its surrogate,
keep the configurations it visits and the 12 moves the environment offers from each
(what it chooses between), render them with the real estimator, and fit the next
surrogate to the base samples and these together.

The episode keys are ``PRNGKey(ALONG_SEED_OFFSET + round)``: disjoint from training
(small seeds), evaluation (``PRNGKey(1_000_003 + s)``, Table IV ``+ 500_000``) and
validation (``PRNGKey(2_000_003 + s)``) keys, so no evaluated episode is ever rendered
for a fit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from squeeze_jax.distill.plan import SampleSet

__all__ = ["ALONG_SEED_OFFSET", "ALONG_SPLIT", "visited", "along_set"]

ALONG_SEED_OFFSET = 3_000_003
ALONG_SPLIT = 3  # frame-seed split id (train 0, held-out 1, moves 2)


def visited(env, act, key, episodes: int):
    """Roll ``act(obs, key) -> action`` out for ``episodes`` episodes of ``env``.

    Returns ``states`` (the batched ``EnvState`` at every step, leading axes
    (max_steps + 1, episodes)) and ``alive`` (max_steps + 1, episodes): whether the episode
    was still running at that step (the initial state is always alive; a state reached
    by the last action of an episode is alive; after the end, not)."""
    import jax
    import jax.numpy as jnp

    from squeeze_jax.rl.env import STOP

    def body(carry, k):
        state, obs, done = carry
        k_act, k_env = jax.random.split(k)
        a = jax.vmap(act)(obs, jax.random.split(k_act, episodes))
        new, new_obs, _, d, _ = jax.vmap(env.step)(jax.random.split(k_env, episodes), state, a)
        moved = ~done & (a != STOP)  # a stop keeps the pose: nothing new to render
        return (new, new_obs, done | d), (new, moved)

    @jax.jit
    def run(key):
        k_reset, k_run = jax.random.split(key)  # as evaluation.rollout splits it
        state0, obs0 = jax.vmap(env.reset)(jax.random.split(k_reset, episodes))
        z = jnp.zeros(episodes, bool)
        _, (states, moved) = jax.lax.scan(
            body, (state0, obs0, z), jax.random.split(k_run, env.config.max_steps)
        )
        return state0, states, moved

    state0, states, moved = run(key)
    cat = lambda a, b: jnp.concatenate([a[None], b], 0)  # noqa: E731
    states = jax.tree_util.tree_map(cat, state0, states)
    alive = jnp.concatenate([jnp.ones((1, episodes), bool), moved], 0)
    return states, np.asarray(alive)


def along_set(
    policy_dir,
    *,
    seed: int,
    round_: int = 0,
    episodes: int = 300,
    max_states: int = 900,
    env_config=None,
) -> SampleSet:
    """The configurations ``policy_dir``'s agent visits on its own surrogate, and the 12
    moves from each, as a sample set (one noise draw each).

    ``max_states`` visited states (uniformly among all visited, seeded) are kept, each
    with its feasible moves. ``extra``: ``configs`` (S, 13, 6) state then moves,
    ``feasible`` (S, 13), ``episode`` and ``step`` of each state. Pose indices are
    negative (``-1 - i``) so the fit never holds them out of its training split."""
    import jax

    from squeeze_jax.distill.collect import frame_seed
    from squeeze_jax.rl.env import STOP, make_env
    from squeeze_jax.rl.policy import load_policy

    pol = load_policy(Path(policy_dir))
    env = make_env(env_config or pol.config.env)

    def act(o, k):
        return pol.act(o, k, True)

    key = jax.random.PRNGKey(ALONG_SEED_OFFSET + int(round_))
    states, alive = visited(env, act, key, episodes)
    steps, eps = np.nonzero(alive)
    rng = np.random.default_rng(ALONG_SEED_OFFSET + int(round_))
    if len(steps) > max_states:
        pick = np.sort(rng.choice(len(steps), max_states, replace=False))
        steps, eps = steps[pick], eps[pick]
    sel = jax.tree_util.tree_map(lambda x: x[steps, eps], states)
    mv = jax.jit(jax.vmap(env.move, in_axes=(0, None)))
    qs = [np.asarray(sel.q, np.float64)]
    feas = [np.ones(len(steps), bool)]
    for a in range(STOP):
        m = mv(sel, np.int32(a))
        qs.append(np.asarray(m.q, np.float64))
        feas.append(np.asarray(m.feasible, bool))
    configs, feasible = np.stack(qs, 1), np.stack(feas, 1)
    keep = feasible.reshape(-1)
    q = configs.reshape(-1, configs.shape[-1])[keep]
    idx = np.arange(len(q))
    seeds = frame_seed(seed, ALONG_SPLIT, idx, np.zeros_like(idx))
    extra = {"configs": configs, "feasible": feasible, "episode": eps, "step": steps}
    return SampleSet(q, -1 - idx, np.zeros_like(idx), seeds, extra)
