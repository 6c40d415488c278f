"""The report's figures: ADD-threshold curves (paper Fig. 5), error distributions, an
example trajectory in the camera image, and an ablation's reward curves (Figs. 8, 9).

Every figure is drawn on matplotlib's Agg backend and written atomically
(``core.plotting``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.plotting import pyplot, save_figure
from squeeze_jax.core.stats import add_auc_unchecked
from squeeze_jax.evaluation.paper import LABELS, METHODS
from squeeze_jax.evaluation.rollouts import ACTION_NAMES
from squeeze_jax.evaluation.tables import CM, DEG, state_errors
from squeeze_jax.rl.env import Env
from squeeze_jax.rl.run_log import ema_curve, read_log
from squeeze_jax.robot.camera import project_unchecked

__all__ = [
    "plot_add_curves",
    "plot_distributions",
    "episode_states",
    "plot_trajectory",
    "plot_ablation",
]


def plot_add_curves(env: Env, rollouts: dict, path: Path, max_threshold: float = 0.05):
    """Paper Fig. 5: fraction of end-effector estimates with ADD below a threshold, over
    0-5 cm (left, as in the paper) and zoomed on where the curves rise (right)."""
    plt = pyplot()
    adds = {}
    for m in METHODS:
        if m in rollouts:
            st = rollouts[m] if m == "initial" else rollouts[m].final
            adds[m] = np.asarray(state_errors(env, st)["add"])
    finite = np.concatenate([a[np.isfinite(a)] for a in adds.values()])
    zoom = min(max_threshold, 1.2 * float(np.percentile(finite, 99))) if finite.size else 0.05
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, hi in zip(axes, (max_threshold, zoom)):
        thr = np.linspace(0, hi, 301)
        for m, add in adds.items():
            curve = (add[None, :] <= thr[:, None]).mean(1)
            auc = float(add_auc_unchecked(jnp.asarray(add), max_threshold))
            ax.plot(thr * CM, curve, label=f"{LABELS[m]} (AUC {auc:.2f})")
        ax.set_xlabel("ADD threshold [cm]")
        ax.set_ylabel("fraction of estimates")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"ADD-threshold curves ({env.config.estimator}), 0-5 cm")
    axes[1].set_title("zoom")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_distributions(env: Env, rollouts: dict, path: Path):
    """Distributions of the single-pose hand-eye εt and εr, before and after, per method."""
    plt = pyplot()
    names = [m for m in METHODS if m in rollouts]
    data_t, data_r = [], []
    for m in names:
        st = rollouts[m] if m == "initial" else rollouts[m].final
        et, er = state_errors(env, st)["hand_eye"]
        et, er = np.asarray(et) * CM, np.asarray(er) * DEG
        data_t.append(et[np.isfinite(et)])
        data_r.append(er[np.isfinite(er)])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, data, lab in ((axes[0], data_t, "εt [cm]"), (axes[1], data_r, "εr [°]")):
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(
            range(1, len(names) + 1),
            [LABELS[m] for m in names],
            rotation=30,
            ha="right",
            fontsize=8,
        )
        ax.set_ylabel(f"hand-eye {lab}")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"Single-pose hand-eye errors ({env.config.estimator}); triangles: means")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def episode_states(env: Env, act: Callable, key, episode: int = 0):
    """Per-step states of one held-out episode (the ``episode``-th of ``rollout``'s key).

    Re-runs ``rollout`` recording the state after every step; returns a list of
    (T_R_E, T_C_E_hat, action) from the initial pose to the end of the episode. The reset
    and the step are jitted once and reused for every step of the episode.
    """
    k_reset, k_run = jax.random.split(key)
    n = episode + 1
    state, obs = jax.jit(jax.vmap(env.reset))(jax.random.split(k_reset, n))

    @jax.jit
    def step(k, state, obs):
        k_act, k_env = jax.random.split(k)
        a = jax.vmap(act)(obs, jax.random.split(k_act, n))
        state, obs, _, d, _ = jax.vmap(env.step)(jax.random.split(k_env, n), state, a)
        return state, obs, a, d

    out = [(state.T_R_E[episode], state.T_C_E_hat[episode], None)]
    for k in jax.random.split(k_run, env.config.max_steps):
        state, obs, a, d = step(k, state, obs)
        out.append((state.T_R_E[episode], state.T_C_E_hat[episode], int(a[episode])))
        if bool(d[episode]):
            break
    return out


def plot_trajectory(env: Env, steps, path: Path):
    """Example episode in the camera image: the whole image (left) and a zoom on the tool
    (right) with the projected model points at the first and last pose, the path of the
    tool-frame origin, and the true (solid) and estimated (dashed) axes at the end."""
    plt = pyplot()
    sc = env.scene
    K = np.asarray(sc.K)
    W, H = sc.image_size
    T_C_R = np.asarray(sc.T_C_R)
    pts = np.asarray(sc.points_E)
    L = 0.05
    axes_E = np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]])
    fig, panels = plt.subplots(1, 2, figsize=(12, 4.8))
    uv_first = uv_last = None
    centres = []
    for i, (T_R_E, _T_hat, _) in enumerate(steps):
        T_C_E = T_C_R @ np.asarray(T_R_E)
        centres.append(np.asarray(project_unchecked(K, T_C_E, np.zeros((1, 3)))[0])[0])
        if i == 0:
            uv_first = np.asarray(project_unchecked(K, T_C_E, pts)[0])
        uv_last = np.asarray(project_unchecked(K, T_C_E, pts)[0])
    c = np.array(centres)
    T_R_E, T_hat, _ = steps[-1]
    axes_uv = [
        (np.asarray(project_unchecked(K, T, axes_E)[0]), style, lab)
        for T, style, lab in (
            (T_C_R @ np.asarray(T_R_E), "-", "true"),
            (np.asarray(T_hat), "--", "estimated"),
        )
    ]
    for ax in panels:
        ax.set_facecolor("0.95")
        ax.scatter(*uv_first.T, s=2, c="tab:blue", alpha=0.35, label="model points, initial")
        ax.scatter(*uv_last.T, s=2, c="tab:green", alpha=0.35, label="model points, final")
        for uv, style, lab in axes_uv:
            for j, col in enumerate(("r", "g", "b")):
                seg = np.stack([uv[0], uv[j + 1]])
                ax.plot(*seg.T, style, c=col, lw=2, label=f"{lab} axes" if j == 0 else None)
        ax.plot(c[:, 0], c[:, 1], "k.-", lw=1, label="tool origin per step")
        ax.set_aspect("equal")
    panels[0].set_xlim(0, W)
    panels[0].set_ylim(H, 0)
    panels[0].set_title("camera image (640x480)")
    allp = np.vstack([uv_first, uv_last, c])
    lo, hi = allp.min(0) - 15, allp.max(0) + 15
    panels[1].set_xlim(lo[0], hi[0])
    panels[1].set_ylim(hi[1], lo[1])
    panels[1].set_title("zoom on the tool")
    panels[1].legend(fontsize=7, loc="best")
    acts = " ".join(ACTION_NAMES[a] for _, _, a in steps[1:] if a is not None)
    fig.suptitle(f"Example episode ({env.config.estimator}): {acts or 'no action'}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_ablation(name: str, results, path: Path):
    """Paper Fig. 8 / 9: the reward curves (EMA 0.8 of the mean episode return) of the
    ablation ``name``'s runs, ``results`` rows ``(label, run_dir, ...)``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label, run_dir, *_ in results:
        rows = read_log(run_dir / "log.jsonl")
        x = np.array([r["env_steps"] for r in rows])
        ax.plot(x, ema_curve([r["mean_return"] for r in rows], 0.8), label=label)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward (EMA 0.8)")
    ax.set_title(f"Ablation: {name} (paper Fig. {'8' if name == 'step_index' else '9'})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
