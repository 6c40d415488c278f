"""Roll out a policy (or a baseline) over held-out initial poses and measure calibration.

Everything here is pure and jittable: ``rollout`` runs ``max_steps`` actions for a batch of
episodes with ``lax.scan`` (a finished episode stays put), so a whole evaluation is one
compiled call. The result holds, per episode, the initial and the final pose, their
estimates, and the number of actions taken; ``hand_eye_errors`` turns them into εt / εr of
the single-pose calibration (Eq. 4) against the true extrinsic.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from squeeze_jax.calibration.single import calibrate_unchecked
from squeeze_jax.core import se3
from squeeze_jax.estimators.marker import T_M_ARUCO, MarkerParams, marker_corners
from squeeze_jax.estimators.registry import family_of
from squeeze_jax.geometry.metrics import add_unchecked, pose_error_unchecked
from squeeze_jax.rl.env import STOP, Env
from squeeze_jax.robot.camera import project_unchecked

__all__ = [
    "Rollout",
    "rollout",
    "hand_eye_errors",
    "end_effector_errors",
    "random_policy",
    "gripper_add",
    "make_oracle",
    "make_model_based",
    "greedy_neighbour",
    "predicted_add",
    "EVAL_SEED_OFFSET",
    "VALIDATION_SEED_OFFSET",
    "ACTION_NAMES",
]

# Evaluation keys are PRNGKey(EVAL_SEED_OFFSET + seed): disjoint from training keys (the
# trainer uses PRNGKey(seed) with small seeds) and from the estimator tuning key.
EVAL_SEED_OFFSET = 1_000_003
# Validation keys PRNGKey(VALIDATION_SEED_OFFSET + seed) are for choosing training settings
# (``eval.py --validation``), so that nothing is tuned on the evaluation episodes.
VALIDATION_SEED_OFFSET = 2_000_003

# The environment's 13 actions by index, as the figures and the videos name them.
ACTION_NAMES = [
    "+x",
    "-x",
    "+y",
    "-y",
    "+z",
    "-z",
    "+rx",
    "-rx",
    "+ry",
    "-ry",
    "+rz",
    "-rz",
    "stop",
]


class Rollout(NamedTuple):
    initial: object  # EnvState at reset, batched
    final: object  # EnvState at the end, batched
    actions: jnp.ndarray  # (episodes, max_steps) int32, -1 after the end
    stopped: jnp.ndarray  # (episodes,) ended by a stop action
    length: jnp.ndarray  # (episodes,) actions taken


def rollout(env: Env, act: Callable, key, episodes: int, *, sees_state: bool = False) -> Rollout:
    """Run ``episodes`` episodes of ``env`` with ``act(obs, key) -> action`` (vmapped).

    The initial poses depend on ``key`` only, so every policy evaluated with the same key
    starts from the same poses. A baseline that plans with the simulator passes
    ``sees_state=True`` and is called as ``act(obs, key, state, env_key)``, where
    ``env_key`` is the key the environment's step will use.
    """
    k_reset, k_run = jax.random.split(key)
    state0, obs0 = jax.vmap(env.reset)(jax.random.split(k_reset, episodes))

    def body(carry, k):
        state, obs, done, stopped, length = carry
        k_act, k_env = jax.random.split(k)
        k_acts = jax.random.split(k_act, episodes)
        k_envs = jax.random.split(k_env, episodes)
        if sees_state:
            a = jax.vmap(act)(obs, k_acts, state, k_envs)
        else:
            a = jax.vmap(act)(obs, k_acts)
        new, new_obs, _, d, info = jax.vmap(env.step)(k_envs, state, a)
        keep = lambda x, y: jnp.where(  # noqa: E731
            done.reshape(done.shape + (1,) * (x.ndim - 1)), x, y
        )
        state = jax.tree_util.tree_map(keep, state, new)
        obs = keep(obs, new_obs)
        stopped = stopped | (~done & info["terminated"] & ~info["truncated"])
        length = length + (~done).astype(jnp.int32)
        a_log = jnp.where(done, -1, a)
        return (state, obs, done | d, stopped, length), a_log

    z = jnp.zeros(episodes, bool)
    init = (state0, obs0, z, z, jnp.zeros(episodes, jnp.int32))
    (final, _, _, stopped, length), actions = jax.lax.scan(
        body, init, jax.random.split(k_run, env.config.max_steps)
    )
    return Rollout(state0, final, actions.T, stopped, length)


def hand_eye_errors(env: Env, states):
    """εt (m), εr (rad) of T_C_R = T_C_E_hat inv(T_R_E) (Eq. 4) against the true T_C_R."""
    T_C_R = calibrate_unchecked(states.T_C_E_hat, states.T_R_E)
    return pose_error_unchecked(jnp.broadcast_to(env.scene.T_C_R, T_C_R.shape), T_C_R)


def end_effector_errors(env: Env, states):
    """εt (m), εr (rad) of the estimate T_C_E_hat against the true T_C_E."""
    return pose_error_unchecked(env.scene.T_C_R @ states.T_R_E, states.T_C_E_hat)


def gripper_add(env: Env, states):
    """ADD (Eq. 1, m) of the estimates over the gripper's model points; +inf if invalid.

    This is the paper's metric (Table II, Fig. 5) whatever points the reward uses.
    """
    T_true = env.scene.T_C_R @ states.T_R_E
    add = add_unchecked(env.scene.points_E, T_true, states.T_C_E_hat)
    return jnp.where(states.est_valid, add, jnp.inf)


def random_policy(env: Env) -> Callable:
    """Uniform over all 13 actions, stop included: the paper's random baseline."""
    return lambda obs, key: jax.random.randint(key, (), 0, env.num_actions)


def make_oracle(env: Env, target: str = "add") -> Callable:
    """Greedy ground-truth oracle: an upper bound no real system has.

    At each step it takes, for every one of the 12 moves, the image the environment would
    take there (the same noise key) and scores it with the ground truth, moves to the
    best-scoring neighbour, and stops when no neighbour beats the current pose. ``target``
    "add": the true ADD of the estimate (the gripper's points; the paper's metric).
    "hand_eye": the true εt of the single-pose calibration (Eq. 4), the evaluation's
    metric. Greedy, so it can stop in a local minimum. Use with ``sees_state=True``.
    """
    if target not in ("add", "hand_eye"):
        raise ValueError(f"target: 'add' or 'hand_eye', got {target!r}")
    sc = env.scene

    def score(T_R_E, T_hat, ok):
        if target == "add":
            s = add_unchecked(sc.points_E, sc.T_C_R @ T_R_E, T_hat)
        else:
            s = pose_error_unchecked(sc.T_C_R, calibrate_unchecked(T_hat, T_R_E))[0]
        return jnp.where(ok & jnp.isfinite(s), s, jnp.inf)

    def act(obs, key, state, env_key):
        def candidate(a):
            m = env.move(state, a)
            T_hat, ok = env.estimate(env_key, sc, m.q)
            return jnp.where(m.moved, score(m.T_R_E, T_hat, ok), jnp.inf)

        scores = jax.vmap(candidate)(jnp.arange(STOP))
        best = jnp.argmin(scores)
        here = score(state.T_R_E, state.T_C_E_hat, state.est_valid)
        return jnp.where(scores[best] < here, best, STOP).astype(jnp.int32)

    return act


def predicted_add(K, T_C_E, keypoints_E, points_E, sigma_px: float = 1.0):
    """Predicted RMS ADD (m) of a pose fitted to ``keypoints_E`` seen with pixel noise.

    First-order propagation: the keypoints' image Jacobian J (2N, 6) with respect to a
    right perturbation of ``T_C_E`` gives Σ = σ² (JᵀJ)⁻¹ (the Cramér-Rao bound of PnP);
    a model point x moves by A_x ξ with A_x = [R, -R[x]ₓ], so E[ADD²] ≈ mean_x tr(A_x Σ
    A_xᵀ). Uses only the pose, the intrinsics and the model: no ground truth.
    """

    def uv(xi):
        T = T_C_E @ se3.make_unchecked(se3.exp_so3_unchecked(xi[3:]), xi[:3])
        return project_unchecked(K, T, keypoints_E)[0].reshape(-1)

    J = jax.jacfwd(uv)(jnp.zeros(6, T_C_E.dtype))
    info = J.T @ J + 1e-12 * jnp.eye(6, dtype=J.dtype)
    cov = sigma_px**2 * jnp.linalg.inv(info)
    R = T_C_E[:3, :3]
    A = jnp.concatenate(
        [jnp.broadcast_to(R, (points_E.shape[0], 3, 3)), -R @ se3.hat(points_E)], axis=-1
    )
    var = jnp.einsum("nij,jk,nik->n", A, cov, A)
    return jnp.sqrt(jnp.mean(var))


def make_model_based(env: Env, min_gain: float = 0.0) -> Callable:
    """Training-free baseline: move to the neighbour of smallest predicted ADD.

    The neighbour's camera pose is predicted from the current estimate through the
    current single-pose calibration (T_C_R_hat = T_C_E_hat inv(T_R_E), Eq. 4) and the
    kinematics; its error from ``predicted_add`` (the PnP covariance of the model's
    keypoints). Stops when no neighbour is predicted better (by the relative ``min_gain``).
    It sees neither the ground truth nor the estimator's bias. The fitted points are the
    gripper's keypoints, or the plate's four corners for the ``marker`` family.
    ``sees_state=True``.
    """
    sc = env.scene
    keypoints_E = sc.keypoints_E
    if family_of(env.config.estimator, env.config.estimator_params) == "marker":
        side = dict(env.config.estimator_params).get("side_m", MarkerParams().side_m)
        side = float(side if side is not None else sc.marker_side)

        T_E_A = se3.inverse_unchecked(sc.T_6_E) @ sc.T_6_M @ jnp.asarray(T_M_ARUCO, sc.T_6_M.dtype)
        keypoints_E = se3.transform_points_unchecked(
            T_E_A, jnp.asarray(marker_corners(side), T_E_A.dtype)
        )

    def act(obs, key, state, env_key):
        T_C_R_hat = state.T_C_E_hat @ se3.inverse_unchecked(state.T_R_E)
        here = predicted_add(sc.K, state.T_C_E_hat, keypoints_E, sc.points_E)

        def neighbour(m):
            return predicted_add(sc.K, T_C_R_hat @ m.T_R_E, keypoints_E, sc.points_E)

        return greedy_neighbour(env, state, neighbour, here, min_gain)

    return act


def greedy_neighbour(env: Env, state, predict: Callable, here, min_gain: float = 0.0):
    """The action of a greedy one-step planner: ``predict(move) -> score`` (lower is
    better) for each of the 12 moves (``env.move``; refused ones and non-finite scores
    never win), the best if it beats ``here`` by the relative ``min_gain`` and the current
    estimate is valid, else the stop. For ``act(obs, key, state, env_key)`` functions."""

    def candidate(a):
        m = env.move(state, a)
        p = predict(m)
        return jnp.where(m.moved & jnp.isfinite(p), p, jnp.inf)

    pred = jax.vmap(candidate)(jnp.arange(STOP))
    best = jnp.argmin(pred)
    go = (pred[best] < (1.0 - min_gain) * here) & state.est_valid
    return jnp.where(go, best, STOP).astype(jnp.int32)
