"""Rendered rollouts: episodes whose every estimate comes from a rendered image (a host
loop, not jittable), with optional MP4 videos of the episodes."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.single import calibrate_unchecked
from squeeze_jax.evaluation.rollouts import ACTION_NAMES, Rollout
from squeeze_jax.perception.render import ARUCO_ID, ImageDetection, RenderError
from squeeze_jax.rl.env import STOP
from squeeze_jax.robot.kinematics import fk_unchecked

__all__ = ["rollout"]

# The environment's jitted pieces, per environment (most recent few): eval.py rolls out
# several methods on one env, and retracing reset and the IK for each cost seconds apiece.
_JITTED: dict[int, tuple[object, dict]] = {}
_JITTED_MAX = 4


def _jitted(env) -> dict:
    hit = _JITTED.get(id(env))
    if hit is not None and hit[0] is env:
        return hit[1]
    fns = {
        "reset": jax.jit(jax.vmap(env.reset)),
        "observe": jax.jit(jax.vmap(env.observe)),
        "move": jax.jit(jax.vmap(env.move)),
        "moves_all": jax.jit(jax.vmap(jax.vmap(env.move, in_axes=(None, 0)), in_axes=(0, None))),
        "reward_add": jax.jit(jax.vmap(env.reward_add)),
        "fk": jax.jit(lambda q: fk_unchecked(env.scene, q)),
    }
    while len(_JITTED) >= _JITTED_MAX:
        _JITTED.pop(next(iter(_JITTED)))
    _JITTED[id(env)] = (env, fns)  # holding env keeps its id from being reused
    return fns


def _draw_overlay(frame_rgb, det: ImageDetection, T_C_E_true, K, text_lines):
    """BGR image with the detected points, true (thin) and estimated (thick) end-effector
    axes, and text. Four points (marker corners) are drawn as the marker's quad."""
    img = np.ascontiguousarray(frame_rgb[:, :, ::-1])
    uv = np.asarray(det.uv, np.float64).reshape(-1, 2)
    ok = np.all(np.isfinite(uv), -1)
    if len(uv) == 4 and ok.all():
        cv2.aruco.drawDetectedMarkers(
            img, [uv.reshape(1, 4, 2).astype(np.float32)], np.array([[ARUCO_ID]])
        )
    else:
        for p in uv[ok]:
            cv2.circle(img, (int(round(p[0])), int(round(p[1]))), 3, (0, 255, 255), 1, cv2.LINE_AA)
    for T, thick in ((T_C_E_true, 1), (det.T_C_E if det.valid else None, 3)):
        if T is None or T[2, 3] <= 0:
            continue
        rvec = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0]
        cv2.drawFrameAxes(img, K, None, rvec, T[:3, 3].reshape(3, 1), 0.08, thick)
    y = 22
    for line in text_lines:
        cv2.putText(img, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(
            img, line, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA
        )
        y += 22
    return img


def rollout(
    env,
    act,
    key,
    episodes: int,
    estimator,
    *,
    video_dir=None,
    video_episodes: int = 0,
    fps: float = 2.0,
    progress: bool = True,
    sees_state: bool = False,
    oracle: str | None = None,
    starts=None,
):
    """``evaluation.rollout`` with every estimate taken from a rendered image (host loop).

    The initial poses are ``env.reset``'s for ``key`` (the same as the jitted rollout's
    with that key); the estimate there and after every move comes from ``estimator``
    (``RenderedMarker`` or ``perception.RenderedEstimator``: ``estimate_one(key, q) ->
    (frame, ImageDetection)``) instead of the surrogate. ``act(obs, key) -> action`` is vmapped
    and jitted; moves use ``env.move`` (IK and validity, jitted). Returns an
    ``evaluation.Rollout`` whose states hold the rendered estimates (and ``add_0`` / ``add_n``
    the reward's ADD of them, ``env.reward_add``), so the report code
    applies unchanged. With ``video_dir``, the first ``video_episodes`` episodes are
    written as ``episode_XXX.mp4`` (overlays: detected corners, true axes thin, estimated
    axes thick, the action and the single-pose hand-eye error).

    ``sees_state=True``: ``act(obs, key, state, env_key)`` also sees the state (the
    model-based baseline). ``oracle`` ("add" or "hand_eye") ignores ``act``: at every step
    each active episode renders and estimates all 12 neighbours, scores them with the ground
    truth (the gripper's ADD, or the single-pose hand-eye εt) and moves to the best one if
    it beats the current pose, keeping the image it scored (``evaluation.make_oracle`` on
    rendered images; 12 renders per step, so slow).

    ``starts = (q (episodes, n), pose6 (episodes, 6))``: the episodes start at these
    configurations (a calibration plan's, ``sj.plan_poses``) instead of ``env.reset``'s;
    ``pose6`` is the commanded pose6 of each (the pose IK reached them for).
    """
    if estimator.scene is not env.scene:
        raise ValueError("estimator: built for another scene than env.scene")
    scene = env.scene
    k_reset, k_run = jax.random.split(key)
    fns = _jitted(env)
    state, _ = fns["reset"](jax.random.split(k_reset, episodes))
    if starts is not None:
        q_s, p_s = (np.asarray(x) for x in starts)
        if q_s.shape != (episodes, scene.n_joints) or p_s.shape != (episodes, 6):
            raise ValueError(
                f"starts: q ({episodes}, {scene.n_joints}) and pose6 ({episodes}, 6), got "
                f"{q_s.shape} and {p_s.shape}"
            )
        q_j = jnp.asarray(q_s, state.q.dtype)
        state = state.replace(
            q=q_j,
            T_R_E=fns["fk"](q_j),
            pose6_cmd=jnp.asarray(p_s, state.pose6_cmd.dtype),
            reset_ok=jnp.ones(episodes, bool),
        )
    observe, move, moves_all = fns["observe"], fns["move"], fns["moves_all"]
    if oracle not in (None, "add", "hand_eye"):
        raise ValueError(f"oracle: None, 'add' or 'hand_eye', got {oracle!r}")
    policy = None if oracle is not None else jax.jit(jax.vmap(act))
    T_C_R = np.asarray(scene.T_C_R, np.float64)
    K = estimator.K
    n_video = min(int(video_episodes), episodes) if video_dir is not None else 0
    writers = {}
    if n_video:
        from pathlib import Path

        vdir = Path(video_dir)
        vdir.mkdir(parents=True, exist_ok=True)
        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
        for e in range(n_video):
            w = cv2.VideoWriter(
                str(vdir / f"episode_{e:03d}.mp4"),
                fourcc,
                fps,
                (estimator.renderer.width, estimator.renderer.height),
            )
            if not w.isOpened():
                raise RenderError(f"cannot open a video writer for {vdir}")
            writers[e] = w

    def he_error_cm(T_hat, T_R_E):
        T = np.asarray(calibrate_unchecked(jnp.asarray(T_hat), jnp.asarray(T_R_E)))
        return float(np.linalg.norm(T[:3, 3] - T_C_R[:3, 3]) * 100)

    points_E = np.asarray(scene.points_E, np.float64)

    def true_score(T_hat, ok, T_R_E):
        if not ok:
            return np.inf
        T_R_E = np.asarray(T_R_E, np.float64)
        if oracle == "hand_eye":
            return he_error_cm(T_hat, T_R_E)
        T_true = T_C_R @ T_R_E
        p_true = points_E @ T_true[:3, :3].T + T_true[:3, 3]
        p_hat = points_E @ T_hat[:3, :3].T + T_hat[:3, 3]
        return float(np.mean(np.linalg.norm(p_hat - p_true, axis=-1)))

    def oracle_step(k, state, done):
        """Greedy ground-truth choice per episode; returns actions and the scored
        estimates at the chosen neighbours."""
        mv = moves_all(state, jnp.arange(STOP))
        m_q, m_T, m_ok = np.asarray(mv.q), np.asarray(mv.T_R_E), np.asarray(mv.moved)
        T_here, ok_here = np.asarray(state.T_C_E_hat), np.asarray(state.est_valid)
        T_R_E_here = np.asarray(state.T_R_E)
        keys = jax.random.split(k, episodes * STOP).reshape(episodes, STOP, -1)
        acts = np.full(episodes, STOP, np.int32)
        chosen = {}
        for e in np.flatnonzero(~done):
            best, best_s = STOP, true_score(T_here[e], bool(ok_here[e]), T_R_E_here[e])
            for a in np.flatnonzero(m_ok[e]):
                _, det = estimator.estimate_one(keys[e, a], m_q[e, a])
                sc = true_score(np.asarray(det.T_C_E), bool(det.valid), m_T[e, a])
                if sc < best_s:
                    best, best_s = int(a), sc
                    chosen[e] = (np.asarray(det.T_C_E, np.float64), bool(det.valid))
            acts[e] = best
        return acts, chosen

    def estimate(k, qs, T_R_Es, idx, step, actions):
        """Rendered estimates for episodes ``idx``; writes their video frames."""
        keys = jax.random.split(k, episodes)
        T = np.tile(np.eye(4), (len(idx), 1, 1))
        ok = np.zeros(len(idx), bool)
        for j, e in enumerate(idx):
            frame, det = estimator.estimate_one(keys[e], qs[e])
            ok[j] = det.valid
            T[j] = det.T_C_E if det.valid else np.eye(4)
            if e in writers and frame is not None:
                T_R_E = np.asarray(T_R_Es[e], np.float64)
                a = actions[e] if actions is not None else None
                he = he_error_cm(T[j], T_R_E) if det.valid else float("nan")
                lines = [
                    f"episode {e}  step {step}  action {ACTION_NAMES[a] if a is not None else '-'}",
                    f"hand-eye et {he:.2f} cm" if det.valid else f"invalid: {det.reason}"[:70],
                    "thin axes: truth  thick axes: estimate",
                ]
                img = _draw_overlay(frame.rgb, det, T_C_R @ T_R_E, K, lines)
                writers[e].write(img)
        return T, ok

    reward_add = fns["reward_add"]

    def with_estimates(st, idx, T, ok):
        T_all = np.array(st.T_C_E_hat, np.float64)
        ok_all = np.array(st.est_valid)
        T_all[idx], ok_all[idx] = T, ok
        T_j = jnp.asarray(T_all, st.T_C_E_hat.dtype)
        ok_j = jnp.asarray(ok_all)
        return T_j, ok_j

    qs = np.asarray(state.q, np.float64)
    all_idx = np.arange(episodes)
    k_run, k0 = jax.random.split(k_run)
    T0, ok0 = estimate(k0, qs, np.asarray(state.T_R_E), all_idx, 0, None)
    T_j, ok_j = with_estimates(state, all_idx, T0, ok0)
    add0 = reward_add(state.T_R_E, T_j, ok_j)
    state = state.replace(T_C_E_hat=T_j, est_valid=ok_j, add_0=add0, add_n=add0)
    initial = state
    obs = observe(state)
    done = np.zeros(episodes, bool)
    stopped = np.zeros(episodes, bool)
    length = np.zeros(episodes, np.int32)
    actions_log = np.full((episodes, env.config.max_steps), -1, np.int32)
    steps = range(env.config.max_steps)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc="rendered rollout", unit="step")
    for n, k in zip(steps, jax.random.split(k_run, env.config.max_steps)):
        if done.all():
            break
        k_act, k_img = jax.random.split(k)
        chosen = None
        if oracle is not None:
            a, chosen = oracle_step(k_act, state, done)
        elif sees_state:
            ks = jax.random.split(k_act, episodes)
            a = np.asarray(policy(obs, ks, state, ks))
        else:
            a = np.asarray(policy(obs, jax.random.split(k_act, episodes)))
        a = np.where(done, STOP, a)
        mv = move(state, jnp.asarray(a))
        moved = np.asarray(mv.moved) & ~done
        active = ~done
        actions_log[active, n] = a[active]
        length += active
        stopped |= active & (a == STOP)
        q_new = np.where(moved[:, None], np.asarray(mv.q), np.asarray(state.q))
        state = state.replace(
            q=jnp.asarray(q_new, state.q.dtype),
            T_R_E=jnp.where(moved[:, None, None], mv.T_R_E, state.T_R_E),
            pose6_cmd=jnp.where(moved[:, None], mv.pose6_cmd, state.pose6_cmd),
            n=jnp.where(active, state.n + 1, state.n).astype(state.n.dtype),
        )
        idx = np.flatnonzero(moved)
        if len(idx):
            if chosen is not None:  # the oracle keeps the images it scored
                T = np.stack([chosen[e][0] for e in idx])
                ok = np.array([chosen[e][1] for e in idx])
            else:
                T, ok = estimate(k_img, q_new, np.asarray(state.T_R_E), idx, n + 1, a)
            T_j, ok_j = with_estimates(state, idx, T, ok)
            add = reward_add(state.T_R_E, T_j, ok_j)
            add_n = jnp.where(jnp.asarray(moved), add, state.add_n)
            state = state.replace(T_C_E_hat=T_j, est_valid=ok_j, add_n=add_n)
        obs = observe(state)
        done = done | (a == STOP) | (np.asarray(state.n) >= env.config.max_steps)
    for w in writers.values():
        w.release()
    return Rollout(
        initial, state, jnp.asarray(actions_log), jnp.asarray(stopped), jnp.asarray(length)
    )
