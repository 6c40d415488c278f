"""The pose-tuning MDP (paper III-B, IV-B; DESIGN §4) as pure functions.

``env = make_env(EnvConfig(estimator="depth"))`` gives ``env.reset(key) -> (state, obs)`` and
``env.step(key, state, action) -> (state, obs, reward, done, info)`` for one arm; ``jax.vmap``
them for a batch. Each step moves the commanded end-effector pose by one of 13 actions
(0-5: ±x, ±y, ±z by ``step_t``; 6-11: ±rx, ±ry, ±rz by ``step_r``; 12: stop), solves IK from
the current joints, and re-estimates T_C_E at the new pose with a fresh noise key. A move
whose IK fails or whose configuration is invalid (limits, collision, out of view) leaves the
arm where it is and sets ``info["infeasible"]``.

Reward (Eq. 2-3): 0 until the stop action; a stop as the n-th action gives
``sj.reward(ADD_n, ADD_0, n)``. An episode ends at the stop or after ``max_steps`` actions
without one (reward 0 there, as in the authors' code); the last pose is then the result.

Termination vs truncation (``info["terminated"]``, ``info["truncated"]``): a stop terminates.
Reaching the step limit sets ``truncated``; whether it also *terminates* depends on whether
the step index is in the state (Pardo et al., "Time Limits in Reinforcement Learning", ICML
2018). With ``include_step=True`` (the paper's state) time is observed, the limit is part of
the MDP and the state at the limit is terminal: no bootstrap. Without the step index the
limit is not observable, so it is a pure truncation and a learner must bootstrap through it
(``time_limit="auto"``, the default; "terminal" or "truncate" force one).

Observation (13): ``[pose6(T_R_E), pose6(T_C_E_hat), n / max_steps]``, scaled (see
``EnvConfig``). Euler angles are taken on the branch nearest a fixed reference, so the
observation is continuous over the workspace (ry near 180° would otherwise wrap).

Validity. An action is an integer scalar in [0, 12]. Called eagerly, ``step`` and ``move``
raise a ``ValueError`` naming ``action`` for anything else (-1, 13, 2.7, an array), and
naming the field for a state that is not usable (``state.q`` non-finite or outside the
joint limits, non-finite ``state.pose6_cmd``, ``state.T_R_E``, ``state.T_C_E_hat``, NaN
``state.add_0`` / ``state.add_n``). Under ``jit`` / ``vmap`` (how the trainer calls them)
the dtype and shape of the action are static and still raise; an out-of-range action is
a refused move (no motion, no new image, no stop): ``info["infeasible"]`` is True and
``info["action_valid"]`` False. A state that is not usable is replaced by a finite one at
home with an invalid estimate (identity, ADD +inf): the step moves nothing and gives
``info["valid"] = False``, ``info["infeasible"] = True`` (for a move), finite outputs.
The environment follows the scene's dtype whether or not ``jax_enable_x64`` is set.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from squeeze_jax import estimators
from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_finite, finite_p, is_concrete
from squeeze_jax.geometry.metrics import add_unchecked
from squeeze_jax.rl.reward import log_ratio_reward
from squeeze_jax.rl.reward import reward as reward_fn
from squeeze_jax.robot import kinematics, sampling, validity
from squeeze_jax.robot.scene import Scene, load_scene

__all__ = [
    "WORKSPACE_POINTS_R",
    "EnvConfig",
    "EnvState",
    "Env",
    "Move",
    "make_env",
    "NUM_ACTIONS",
    "STOP",
    "continuous_rpy",
]

NUM_ACTIONS = 13
STOP = 12
_PI = np.pi
# The "workspace" reward's points (m, base frame R): a 3x3x3 grid over x in [0, 0.6],
# y in [-0.3, 0.3], z in [0, 0.5], the volume the arm reaches in front of its base.
WORKSPACE_POINTS_R = np.stack(
    np.meshgrid([0.0, 0.3, 0.6], [-0.3, 0.0, 0.3], [0.0, 0.25, 0.5], indexing="ij"), -1
).reshape(-1, 3)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Environment configuration. Lengths in metres, angles in radians.

    estimator: a registered name (``estimators.names()``): a family ("keypoint", "depth",
      "zero_shot", "marker"), "distilled" (a surrogate of an image estimator;
      ``estimator_params=(("path", DIR),)``) or "rendered"; an
      ``estimators.Estimator``, or any function ``estimate(key, scene, q) -> (T, valid)``
      for one configuration q (n,) (plug in your own estimator).
    estimator_seed / estimator_params: passed to ``estimators.make`` for a name.
    step_t / step_r: action step sizes; None takes the estimator family's (paper IV-F2).
    rotation_mode: "euler" adds ±step_r to the commanded rpy (the authors' code);
      "base" rotates about the base frame's axes at the tool position (the paper's text).
    max_steps: actions per episode before truncation (paper: 10).
    include_step: put n / max_steps in the state (the paper's state; ablation: False
      gives a 12-D state).
    normalize_obs: scale the state: base pose relative to the centre of ``ranges``
      divided by its half-widths; camera-frame translation in metres and rpy relative to
      ``obs_ref_rpy_C`` in radians. False gives raw metres and radians.
    ranges: the initial-pose box (paper: ``sampling.PAPER_RANGES``).
    ik_iters: IK iterations per step (warm-started from the current joints).
    max_reset_tries: candidates drawn at reset before giving up (flagged in the state).
    time_limit: "auto" (terminal if the step index is observed, else a truncation to
      bootstrap through), "terminal" or "truncate".
    reward_points: which points the reward's ADD (Eq. 1-3) averages over. "end_effector"
      (the paper): the gripper's model points. "workspace" (our extension): a 3x3x3 grid
      spanning the robot's workspace (``WORKSPACE_POINTS_R``, fixed in the base frame),
      carried by the estimated calibration: ADD = mean_X ||T_C_R X - T_C_R_hat X|| with
      T_C_R_hat = T_C_E_hat inv(T_R_E) (Eq. 4). It scores the calibration where the robot
      works, so rotation errors count with their lever arm, as they do in εt. "base": the
      single point at the base origin, so the reward's ADD is the hand-eye translation
      error εt of the single-pose calibration itself.
    reward: "paper" (Eq. 2-3: 0 for a move, the discrete 8/4/2/1 of ADD_n against ADD_0 at
      the stop, -1 for a stop as the first action) or "log_ratio" (our extension): every
      move earns log(ADD_before / ADD_after), clipped to ±``reward.LOG_RATIO_CLIP`` (2),
      and a stop 0, so an episode's return telescopes to log(ADD_0 / ADD_n): it pays for
      how much the error fell, not only whether it fell, and at the move that did it.
    cell: a cell file (``sj.load_cell``) whose scene the env runs in; None: the shipped
      Gen3 Lite scene. ``ranges`` and the step sizes are not taken from it here (train.py
      copies them into the config, so the config says what ran).
    kinematics: "chain" (the compiled chain, default) or "mjx" (``mjx.kinematics`` and
      MJX's Jacobians for every FK, Jacobian and IK step; ``kinematics.with_backend``).
    """

    estimator: Any = "depth"
    estimator_seed: int = 0
    estimator_params: tuple = ()
    step_t: float | None = None
    step_r: float | None = None
    rotation_mode: str = "euler"
    max_steps: int = 10
    include_step: bool = True
    normalize_obs: bool = True
    ranges: sampling.PoseRanges = sampling.PAPER_RANGES
    ik_iters: int = 15
    max_reset_tries: int = 64
    time_limit: str = "auto"
    obs_ref_rpy_R: tuple = (0.0, _PI, 0.0)
    obs_ref_rpy_C: tuple = (0.0, 0.0, _PI)
    reward_points: str = "end_effector"
    reward: str = "paper"
    cell: str | None = None
    kinematics: str = "chain"

    def validate(self) -> None:
        if self.kinematics not in ("chain", "mjx"):
            raise ValueError(f"kinematics: 'chain' or 'mjx', got {self.kinematics!r}")
        if self.reward_points not in ("end_effector", "workspace", "base"):
            raise ValueError(
                f"reward_points: 'end_effector', 'workspace' or 'base', got {self.reward_points!r}"
            )
        if self.reward not in ("paper", "log_ratio"):
            raise ValueError(f"reward: 'paper' or 'log_ratio', got {self.reward!r}")
        if self.rotation_mode not in ("euler", "base"):
            raise ValueError(f"rotation_mode: 'euler' or 'base', got {self.rotation_mode!r}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps: must be >= 1, got {self.max_steps}")
        if self.time_limit not in ("auto", "terminal", "truncate"):
            raise ValueError(
                f"time_limit: 'auto', 'terminal' or 'truncate', got {self.time_limit!r}"
            )
        if self.ik_iters < 1 or self.max_reset_tries < 1:
            raise ValueError("ik_iters and max_reset_tries must be >= 1")
        for name in ("step_t", "step_r"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a positive number, got {v}")
        if isinstance(self.estimator, str) and self.estimator not in estimators.names():
            raise ValueError(
                f"estimator: unknown estimator {self.estimator!r}; choose from "
                f"{sorted(estimators.names())} or pass a function"
            )
        if not isinstance(self.estimator, str) and not callable(self.estimator):
            raise ValueError("estimator: a family name or a callable estimate(key, scene, q)")


@struct.dataclass
class EnvState:
    q: jnp.ndarray  # (n,) joints
    pose6_cmd: jnp.ndarray  # (6,) commanded pose6 of E in R (euler mode integrates it)
    T_R_E: jnp.ndarray  # (4, 4) forward kinematics at q
    T_C_E_hat: jnp.ndarray  # (4, 4) the estimate at q
    est_valid: jnp.ndarray  # () the estimate is valid
    add_0: jnp.ndarray  # () the reward's ADD of the initial estimate (m)
    add_n: jnp.ndarray  # () the reward's ADD of the current estimate (m)
    n: jnp.ndarray  # () int32, actions taken
    reset_ok: jnp.ndarray  # () a valid initial pose was found


class Move(NamedTuple):
    """Where an action takes the arm, before any image is taken (``env.move``)."""

    q: jnp.ndarray  # (n,) joints after the action (unchanged if refused or a stop)
    T_R_E: jnp.ndarray  # (4, 4)
    pose6_cmd: jnp.ndarray  # (6,)
    feasible: jnp.ndarray  # () IK converged and the configuration is valid
    moved: jnp.ndarray  # () feasible and not a stop


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
    """Pure functions of the MDP plus what a learner needs to know about it."""

    config: EnvConfig
    scene: Scene
    estimate: Callable  # (key, scene, q (n,)) -> (T_C_E_hat, valid)
    step_t: float
    step_r: float
    reset: Callable
    step: Callable
    observe: Callable
    obs_dim: int
    num_actions: int = NUM_ACTIONS
    move: Callable | None = None  # (state, action) -> Move; kinematics only, no image
    # (T_R_E, T_C_E_hat, valid) -> the reward's ADD (m; +inf if invalid), for estimates
    # taken outside the env (e.g. from rendered images)
    reward_add: Callable | None = None
    # (state, action) -> (pose6_cmd, T_R_E_target): the pose an action commands, before IK
    # (what a real robot is sent, ``sj.deploy``); a stop commands the current pose
    target: Callable | None = None


def continuous_rpy(R, ref):
    """The rpy of R on the Euler branch and 2π-shift nearest ``ref`` (3,).

    Both (rx, ry, rz) and (rx + π, π - ry, rz + π) give the same matrix; this picks the one
    closest to ``ref`` with each angle wrapped into ``ref ± π``.
    """
    a = se3.matrix_to_rpy_unchecked(R)
    b = jnp.stack([a[..., 0] + _PI, _PI - a[..., 1], a[..., 2] + _PI], -1)
    ref = jnp.asarray(ref, a.dtype)

    def near(x):
        return ref + jnp.mod(x - ref + _PI, 2 * _PI) - _PI

    a, b = near(a), near(b)
    pick_a = jnp.sum((a - ref) ** 2, -1) <= jnp.sum((b - ref) ** 2, -1)
    return jnp.where(pick_a[..., None], a, b)


def _action(action):
    """``(action as int32, in range)``: the boundary of ``step`` and ``move``.

    Eagerly: a ``ValueError`` naming ``action`` unless it is an integer scalar in
    [0, NUM_ACTIONS). Under tracing the dtype and the shape are static and checked the same
    way; the range becomes the traced flag (True for a concrete, checked action).
    """
    want = f"an integer scalar in [0, {NUM_ACTIONS - 1}]"
    if isinstance(action, bool | np.bool_) or action is None or isinstance(action, str | bytes):
        raise ValueError(f"action: expected {want}, got {action!r}")
    if isinstance(action, numbers.Integral):
        if not 0 <= action < NUM_ACTIONS:
            raise ValueError(f"action: expected {want}, got {action}")
        return jnp.asarray(action, jnp.int32), True
    if isinstance(action, numbers.Real):
        raise ValueError(f"action: expected {want}, got the float {action!r}")
    dtype, shape = getattr(action, "dtype", None), getattr(action, "shape", None)
    if dtype is None or shape is None:
        try:
            a = np.asarray(action)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action: expected {want}, got {type(action).__name__}") from e
        dtype, shape = a.dtype, a.shape
    if not np.issubdtype(np.dtype(dtype), np.integer):
        raise ValueError(f"action: expected {want}, got dtype {np.dtype(dtype)}")
    if tuple(shape) != ():
        raise ValueError(f"action: expected {want}, got shape {tuple(shape)}")
    if is_concrete(action):
        v = int(np.asarray(action))
        if not 0 <= v < NUM_ACTIONS:
            raise ValueError(f"action: expected {want}, got {v}")
        return jnp.asarray(action, jnp.int32), True
    a = jnp.asarray(action)
    ok = (a >= 0) & (a < NUM_ACTIONS)
    return jnp.where(ok, a, STOP).astype(jnp.int32), ok


def _resolve_estimator(cfg: EnvConfig):
    if isinstance(cfg.estimator, str):
        est = estimators.make(cfg.estimator, cfg.estimator_seed, **dict(cfg.estimator_params))
        return est.single, est.step_t, est.step_r
    if isinstance(cfg.estimator, estimators.Estimator):
        return cfg.estimator.single, cfg.estimator.step_t, cfg.estimator.step_r
    return cfg.estimator, 0.002, float(np.deg2rad(2.0))


def make_env(config: EnvConfig | None = None, scene: Scene | None = None) -> Env:
    """Build the environment for ``config`` (default: depth estimator, paper settings)."""
    cfg = config or EnvConfig()
    cfg.validate()
    if scene is None:
        if cfg.cell is not None:
            from squeeze_jax.robot.cell import load_cell

            scene = load_cell(cfg.cell).scene
        else:
            scene = load_scene()
    if cfg.kinematics != scene.kinematics:
        scene = kinematics.with_backend(scene, cfg.kinematics)
    estimate, st, sr = _resolve_estimator(cfg)
    step_t = float(cfg.step_t if cfg.step_t is not None else st)
    step_r = float(cfg.step_r if cfg.step_r is not None else sr)
    lo, hi = np.asarray(cfg.ranges.low), np.asarray(cfg.ranges.high)
    centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2, 1e-6)
    ref_R = np.asarray(cfg.obs_ref_rpy_R)
    ref_C = np.asarray(cfg.obs_ref_rpy_C)
    # Action table: the pose6 increment of each action (stop = 0).
    deltas = np.zeros((NUM_ACTIONS, 6), np.float32)
    for a in range(12):
        deltas[a, a // 2] = (step_t if a < 6 else step_r) * (1.0 if a % 2 == 0 else -1.0)
    dtype = scene.q_low.dtype
    deltas = jnp.asarray(deltas)
    centre, half = jnp.asarray(centre, dtype), jnp.asarray(half, dtype)
    limit_is_terminal = cfg.time_limit == "terminal" or (
        cfg.time_limit == "auto" and cfg.include_step
    )

    def observe(state: EnvState):
        p_R = jnp.concatenate([state.T_R_E[:3, 3], continuous_rpy(state.T_R_E[:3, :3], ref_R)])
        T_hat = state.T_C_E_hat
        p_C = jnp.concatenate([T_hat[:3, 3], continuous_rpy(T_hat[:3, :3], ref_C)])
        if cfg.normalize_obs:
            p_R = (p_R - centre) / half
            p_C = p_C - jnp.concatenate([jnp.zeros(3, dtype), jnp.asarray(ref_C, dtype)])
        parts = [p_R, p_C]
        if cfg.include_step:
            parts.append((state.n / cfg.max_steps)[None])
        return jnp.concatenate(parts).astype(jnp.float32)

    workspace_R = jnp.asarray(WORKSPACE_POINTS_R, dtype)

    def _reward_points_E(T_R_E):
        if cfg.reward_points == "end_effector":
            return scene.points_E
        X_R = workspace_R if cfg.reward_points == "workspace" else jnp.zeros((1, 3), dtype)
        return se3.transform_points_unchecked(se3.inverse_unchecked(T_R_E), X_R)

    def reward_add(T_R_E, T_hat, ok):
        T_true = scene.T_C_R @ T_R_E
        return jnp.where(ok, add_unchecked(_reward_points_E(T_R_E), T_true, T_hat), jnp.inf)

    def _estimate(key, q, T_R_E):
        T_hat, ok = estimate(key, scene, q)
        T_hat = jnp.asarray(T_hat).astype(dtype)
        ok = jnp.asarray(ok, bool) & finite_p(T_hat, 2)
        T_hat = jnp.where(ok, T_hat, jnp.eye(4, dtype=dtype))  # finite placeholder
        return T_hat, ok, reward_add(T_R_E, T_hat, ok)

    def reset(key):
        def cond(c):
            return (~c[-1]) & (c[1] < cfg.max_reset_tries)

        def body(c):
            key, tries, *_ = c
            key, k_pose, k_est = jax.random.split(key, 3)
            s = sampling.sample_one(scene, k_pose, cfg.ranges, 1, cfg.ik_iters * 2, 0.0, 10.0)
            T_hat, ok, add = _estimate(k_est, s.q, s.T_R_E)
            return key, tries + 1, s.q, s.pose6, s.T_R_E, T_hat, ok, add, s.ok & ok

        q0 = scene.q_home
        T0 = kinematics.fk_unchecked(scene, q0)
        init = (
            key,
            jnp.array(0, jnp.int32),
            q0,
            jnp.zeros(6, dtype),
            T0,
            T0,
            jnp.array(False),
            jnp.array(jnp.inf, dtype),
            jnp.array(False),
        )
        _, _, q, p6, T_R_E, T_hat, ok, add, found = jax.lax.while_loop(cond, body, init)
        state = EnvState(q, p6, T_R_E, T_hat, ok, add, add, jnp.array(0, jnp.int32), found)
        return state, observe(state)

    def _target(state: EnvState, action):
        d = deltas[action]
        pose6 = state.pose6_cmd + d
        if cfg.rotation_mode == "euler":
            return pose6, se3.from_pose6_unchecked(pose6)
        R = se3.exp_so3_unchecked(d[3:]) @ state.T_R_E[:3, :3]
        T = se3.make_unchecked(R, state.T_R_E[:3, 3] + d[:3])
        return jnp.concatenate([T[:3, 3], continuous_rpy(R, ref_R)]), T

    # Constants, computed by one jitted call (run eagerly, each op is compiled on its own:
    # seconds), with the chain's FK on every backend (equal to MJX's to float rounding,
    # tests/robot/test_cell.py; an eager MJX FK took about 20 s on a CPU).
    @jax.jit
    def _home():
        T = kinematics.fk_unchecked(scene.replace(kinematics="chain"), scene.q_home)
        return T, jnp.concatenate([T[:3, 3], continuous_rpy(T[:3, :3], ref_R)])

    T_home, pose6_home = _home()
    inf = jnp.asarray(jnp.inf, dtype)

    def _check_state(state: EnvState):
        """Eagerly (concrete state): a ``ValueError`` naming the unusable field."""
        if not is_concrete(state.q, state.pose6_cmd, state.T_R_E, state.T_C_E_hat):
            return
        kinematics.check_q(scene, state.q, "state.q")
        for name in ("pose6_cmd", "T_R_E", "T_C_E_hat"):
            check_finite(f"state.{name}", getattr(state, name))
        for name in ("add_0", "add_n"):
            if is_concrete(getattr(state, name)) and np.any(np.isnan(getattr(state, name))):
                raise ValueError(f"state.{name}: is NaN")

    def _sanitize_state(state: EnvState):
        """``(state, usable)``: an unusable state (only possible under tracing) becomes a
        finite one at home with an invalid estimate."""
        ok = (
            kinematics.within_limits(scene, state.q)
            & finite_p(state.pose6_cmd, 1)
            & finite_p(state.T_R_E, 2)
            & finite_p(state.T_C_E_hat, 2)
            & ~jnp.isnan(state.add_0)
            & ~jnp.isnan(state.add_n)
        )
        pick = lambda a, b: jnp.where(ok, a, b)  # noqa: E731
        clean = state.replace(
            q=pick(state.q, scene.q_home),
            pose6_cmd=pick(state.pose6_cmd, pose6_home),
            T_R_E=pick(state.T_R_E, T_home),
            T_C_E_hat=pick(state.T_C_E_hat, jnp.eye(4, dtype=dtype)),
            est_valid=state.est_valid & ok,
            add_0=pick(state.add_0, inf),
            add_n=pick(state.add_n, inf),
        )
        return clean, ok

    def _move(state: EnvState, action, action_ok, state_ok) -> Move:
        is_stop = action == STOP
        pose6, T_target = _target(state, action)
        res = kinematics.ik_unchecked(scene, state.q, T_target, cfg.ik_iters)
        feasible = res.ok & validity.validity_unchecked(scene, res.q, 0.0, 10.0).valid
        feasible = feasible & action_ok & state_ok
        moved = feasible & ~is_stop
        q = jnp.where(moved, res.q, state.q)
        T_R_E = jnp.where(moved, kinematics.fk_unchecked(scene, res.q), state.T_R_E)
        pose6 = jnp.where(moved, pose6, state.pose6_cmd)
        return Move(q, T_R_E, pose6, feasible, moved)

    def target(state: EnvState, action):
        """The commanded ``(pose6_cmd, T_R_E_target)`` of ``action`` (no IK, no checks of
        reachability); a stop keeps ``state.pose6_cmd`` and ``state.T_R_E``."""
        action, _ = _action(action)
        _check_state(state)
        pose6, T = _target(state, action)
        stop = action == STOP
        return jnp.where(stop, state.pose6_cmd, pose6), jnp.where(stop, state.T_R_E, T)

    def move(state: EnvState, action) -> Move:
        """Where ``action`` takes the arm (kinematics only). Refused (``feasible`` False,
        nothing moves) for an out-of-range traced action or an unusable traced state."""
        action, action_ok = _action(action)
        _check_state(state)
        state, state_ok = _sanitize_state(state)
        return _move(state, action, action_ok, state_ok)

    def step(key, state: EnvState, action):
        action, action_ok = _action(action)
        _check_state(state)
        state, state_ok = _sanitize_state(state)
        is_stop = action_ok & (action == STOP)
        q, T_R_E, pose6, feasible, moved = _move(state, action, action_ok, state_ok)
        T_new, ok_new, add_new = _estimate(key, q, T_R_E)
        # A stop (or a refused move) keeps the pose; only a move takes a new image.
        T_hat = jnp.where(moved, T_new, state.T_C_E_hat)
        est_valid = jnp.where(moved, ok_new, state.est_valid)
        add_n = jnp.where(moved, add_new, state.add_n)
        n = state.n + 1
        if cfg.reward == "paper":
            r = jnp.where(is_stop, reward_fn(add_n, state.add_0, n), 0.0)
        else:
            r = jnp.where(moved, log_ratio_reward(state.add_n, add_n), 0.0)
        r = r.astype(jnp.float32)
        truncated = (n >= cfg.max_steps) & ~is_stop
        terminated = is_stop | (truncated & limit_is_terminal)
        new = EnvState(
            q,
            pose6,
            T_R_E,
            T_hat,
            est_valid,
            state.add_0,
            add_n,
            n.astype(jnp.int32),
            state.reset_ok,
        )
        info = {
            "add": add_n,
            "add_0": state.add_0,
            "T_C_E": scene.T_C_R @ T_R_E,
            "T_C_E_hat": T_hat,
            "valid": est_valid,
            "infeasible": ~feasible & ~is_stop,
            "action_valid": jnp.asarray(action_ok),
            "terminated": terminated,
            "truncated": truncated,
        }
        return new, observe(new), r, terminated | truncated, info

    obs_dim = 13 if cfg.include_step else 12
    return Env(
        cfg,
        scene,
        estimate,
        step_t,
        step_r,
        reset,
        step,
        observe,
        obs_dim,
        move=move,
        reward_add=reward_add,
        target=target,
    )
