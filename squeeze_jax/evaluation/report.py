"""Paper-style evaluation reports (Tables I-IV, Fig. 5) from held-out rollouts.

``evaluate`` rolls every method out from the same held-out initial poses; ``build_report``
turns the rollouts into a JSON-able dict (report.json) with, per method and target, the
statistics of ``sj.summary`` for εt (cm) and εr (°) and the ADD AUC; ``to_markdown``
writes report.md with the paper's numbers beside ours; the ``plot_*`` functions write the
figures. SI units inside, cm / ° only here, in the reports.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.calibration.handeye import (
    HAND_EYE_METHODS,
    calibrate_multi_unchecked,
    hand_eye_unchecked,
)
from squeeze_jax.core import se3
from squeeze_jax.core.stats import add_auc_unchecked, summary_unchecked
from squeeze_jax.evaluation import rollouts as E
from squeeze_jax.geometry.metrics import pose_error_unchecked
from squeeze_jax.rl.env import Env
from squeeze_jax.robot.camera import project_unchecked

__all__ = [
    "PAPER",
    "PAPER_NAMES",
    "METHODS",
    "evaluate",
    "build_report",
    "to_markdown",
    "table_iv",
    "plot_add_curves",
    "plot_distributions",
    "plot_trajectory",
]

METHODS = (
    "initial",
    "agent",
    "agent_sampled",
    "random",
    "oracle",
    "oracle_hand_eye",
    "model_based",
)
LABELS = {
    "initial": "initial pose",
    "agent": "agent (argmax)",
    "agent_sampled": "agent (sampled)",
    "random": "random policy",
    "oracle": "greedy GT oracle (ADD)",
    "oracle_hand_eye": "greedy GT oracle (hand-eye εt)",
    "model_based": "model-based (PnP covariance)",
}
PAPER_NAMES = {
    "depth": "DenseFusion",
    "keypoint": "DOPE",
    "zero_shot": "FoundationPose",
    "marker": "ArUco marker",
}
_CM, _DEG = 100.0, 180.0 / np.pi

# The paper's simulation results (DESIGN §8; paper Tables I-IV), cm and degrees.
# Table I: {family: {method: {target: (et_mean, et_median, er_mean, er_median)}}}.
PAPER = {
    "table1": {
        "depth": {
            "initial": {
                "hand_eye": (2.057, 0.653, 4.563, 0.935),
                "end_effector": (0.312, 0.083, 4.562, 0.920),
            },
            "agent": {
                "hand_eye": (0.687, 0.612, 1.127, 0.860),
                "end_effector": (0.087, 0.065, 1.127, 0.860),
            },
        },
        "keypoint": {
            "initial": {
                "hand_eye": (7.528, 2.751, 11.087, 5.743),
                "end_effector": (5.325, 1.256, 11.086, 5.730),
            },
            "agent": {
                "hand_eye": (3.225, 2.129, 7.137, 4.729),
                "end_effector": (1.479, 1.158, 7.137, 4.729),
            },
        },
        "zero_shot": {
            "initial": {
                "hand_eye": (2.328, 2.264, 4.604, 4.715),
                "end_effector": (0.423, 0.416, 4.604, 4.715),
            },
            "agent": {
                "hand_eye": (1.822, 1.797, 3.226, 2.844),
                "end_effector": (0.237, 0.188, 3.227, 2.844),
            },
        },
        "marker": {
            "initial": {"end_effector": (0.702, 0.689, 0.998, 0.892)},
            "agent": {"end_effector": (0.664, 0.665, 0.956, 0.827)},
        },
    },  # fmt: skip
    "table2": {"depth": (91.77, 96.96), "keypoint": (66.12, 68.54), "zero_shot": (92.74, 94.70)},
    "table3": {
        "depth": ((0.587, 0.789), (0.528, 0.710)),
        "keypoint": ((1.115, 3.067), (0.892, 2.027)),
        "zero_shot": ((1.958, 3.815), (1.228, 1.625)),
    },
    # Table IV: mean εt cm, mean εr ° of the AX=XB calibration from 20 viewpoints.
    "table4": {
        "tsai": ((2.100, 0.962), (1.162, 0.497)),
        "park": ((2.039, 1.071), (1.136, 0.535)),
        "horaud": ((2.040, 1.074), (1.135, 0.537)),
        "daniilidis": ((1.729, 0.922), (1.053, 0.466)),
    },
}


# --------------------------------------------------------------------------- rollouts


def evaluate(env: Env, policies: dict[str, tuple[Callable, bool]], key, episodes: int):
    """Roll each ``name -> (act, sees_state)`` out over the same ``episodes`` initial poses.

    Returns ``{name: Rollout}`` plus ``"initial"`` (the initial states). All methods are
    one compiled program (the policy chosen by ``lax.switch`` on an index argument), run
    once per method: the environment's reset and step, which dominate the compile, are
    compiled once rather than once per method. All share ``key``, so they start from
    identical poses (checked).
    """
    names = list(policies)
    if not names:
        raise ValueError("evaluate: no policies given")

    def as_state_policy(act, sees_state):
        if sees_state:
            return lambda o, k, s, ek: jnp.asarray(act(o, k, s, ek), jnp.int32)
        return lambda o, k, s, ek: jnp.asarray(act(o, k), jnp.int32)

    branches = [as_state_policy(*policies[n]) for n in names]

    @jax.jit
    def run(k, index):
        def act(o, kk, s, ek):
            return jax.lax.switch(index, branches, o, kk, s, ek)

        return E.rollout(env, act, k, episodes, sees_state=True)

    out = {}
    initial = None
    for i, name in enumerate(names):
        r = jax.block_until_ready(run(key, jnp.asarray(i, jnp.int32)))
        if initial is None:
            initial = r.initial
        elif not np.array_equal(np.asarray(initial.q), np.asarray(r.initial.q)):
            raise AssertionError("evaluate: rollouts did not start from the same poses")
        out[name] = r
    out["initial"] = initial
    return out


def _errors(env: Env, states):
    he = E.hand_eye_errors(env, states)
    ee = E.end_effector_errors(env, states)
    return {"hand_eye": he, "end_effector": ee, "add": E.gripper_add(env, states)}


def _stats(et, er, add):
    s_t = summary_unchecked(jnp.asarray(et) * _CM)
    s_r = summary_unchecked(jnp.asarray(er) * _DEG)
    return {
        "et_cm": {k: float(v) for k, v in s_t._asdict().items()},
        "er_deg": {k: float(v) for k, v in s_r._asdict().items()},
        "add_auc": float(add_auc_unchecked(jnp.asarray(add), 0.05)),
    }


def _multi_pose(env: Env, states, k: int):
    """Table III: calibrate_multi over groups of k consecutive episodes' final poses."""
    n = (states.q.shape[0] // k) * k
    if n == 0:
        return None
    T_hat = states.T_C_E_hat[:n].reshape(-1, k, 4, 4)
    T_R_E = states.T_R_E[:n].reshape(-1, k, 4, 4)
    P = env.scene.points_E
    w = states.est_valid[:n].reshape(-1, k, 1).astype(T_hat.dtype)
    w = jnp.broadcast_to(w, w.shape[:-1] + (P.shape[0],))  # an invalid pose weighs nothing
    T_C_R, ok = calibrate_multi_unchecked(T_hat, T_R_E, P, w)
    et, er = pose_error_unchecked(jnp.broadcast_to(env.scene.T_C_R, T_C_R.shape), T_C_R)
    et, er = jnp.where(ok, et, jnp.inf), jnp.where(ok, er, jnp.inf)
    return {
        "poses_per_calibration": k,
        "calibrations": int(T_C_R.shape[0]),
        "et_cm": {kk: float(v) for kk, v in summary_unchecked(et * _CM)._asdict().items()},
        "er_deg": {kk: float(v) for kk, v in summary_unchecked(er * _DEG)._asdict().items()},
    }


def table_iv(env: Env, rollouts: dict, viewpoints: int = 20, methods=HAND_EYE_METHODS):
    """Table IV: AX=XB calibration (each solver) from ``viewpoints`` marker poses.

    Consecutive episodes form one calibration; the marker pose in the camera is the
    estimate's ``T_C_M_hat = T_C_E_hat T_E_M`` with the nominal plate mounting, so a
    mounting error of the estimator's setup is part of what the solvers must absorb.
    """
    sc = env.scene
    T_E_M = se3.inverse_unchecked(sc.T_6_E) @ sc.T_6_M
    out = {}
    for name in ("initial", "agent"):
        st = rollouts[name] if name == "initial" else rollouts[name].final
        n = (st.q.shape[0] // viewpoints) * viewpoints
        if n == 0:
            return None
        T_R_E = st.T_R_E[:n].reshape(-1, viewpoints, 4, 4)
        T_C_M = (st.T_C_E_hat @ T_E_M)[:n].reshape(-1, viewpoints, 4, 4)
        ok_est = jnp.all(st.est_valid[:n].reshape(-1, viewpoints), axis=-1)
        rows = {}
        for m in methods:
            T_C_R, _, ok = hand_eye_unchecked(T_R_E, T_C_M, method=m)
            ok = np.asarray(ok & ok_est)
            et, er = pose_error_unchecked(jnp.broadcast_to(sc.T_C_R, T_C_R.shape), T_C_R)
            # Statistics over the valid calibrations (a calibration with an undetected
            # viewpoint or a degenerate motion set is not made); "valid" is their share.
            et, er = np.asarray(et)[ok], np.asarray(er)[ok]
            nan = {k: float("nan") for k in ("mean", "std", "median", "mad", "iqr_mean", "iqr_std")}
            rows[m] = {
                "et_cm": {k: float(v) for k, v in summary_unchecked(et * _CM)._asdict().items()}
                if ok.any()
                else nan,
                "er_deg": {k: float(v) for k, v in summary_unchecked(er * _DEG)._asdict().items()}
                if ok.any()
                else nan,
                "valid": float(ok.mean()),
            }
        out[name] = rows
    out["viewpoints"] = viewpoints
    out["calibrations"] = int(n // viewpoints)
    return out


def build_report(env: Env, rollouts: dict, meta: dict, multi_pose_k: int = 10) -> dict:
    """The report.json content: Tables I-III (and IV when given), squeeze ratio, meta."""
    methods = {}
    for name in METHODS:
        if name not in rollouts:
            continue
        states = rollouts[name] if name == "initial" else rollouts[name].final
        err = _errors(env, states)
        # Table I is over the valid estimates (an invalid one has no pose to score; its
        # placeholder would add metres); Table II's ADD counts an invalid one as +inf.
        ok = np.asarray(states.est_valid, bool)
        row = {
            t: _stats(*(np.asarray(e)[ok] for e in err[t]), err["add"])
            for t in ("hand_eye", "end_effector")
        }
        row["valid"] = float(ok.mean())
        if name != "initial":
            r = rollouts[name]
            row["stopped"] = float(jnp.mean(r.stopped))
            row["mean_length"] = float(jnp.mean(r.length))
        row["multi_pose"] = _multi_pose(env, states, multi_pose_k)
        methods[name] = row
    rep = {"meta": meta, "methods": methods}
    he = {m: methods[m]["hand_eye"]["et_cm"]["mean"] for m in methods}
    if {"initial", "agent"} <= he.keys():
        rep["relative_reduction"] = {m: 1.0 - he[m] / he["initial"] for m in he if m != "initial"}
        gain_agent = he["initial"] - he["agent"]
        for oracle, key in (
            ("oracle", "squeeze_ratio"),
            ("oracle_hand_eye", "squeeze_ratio_hand_eye"),
        ):
            if oracle in he:
                gain = he["initial"] - he[oracle]
                rep[key] = gain_agent / gain if gain > 0 else None
    return rep


# --------------------------------------------------------------------------- markdown


def _ms(d, a, b, digits=3):
    return f"{d[a]:.{digits}f}±{d[b]:.{digits}f}"


def _paper_row(family, method, target):
    p = PAPER["table1"].get(family, {}).get(method, {}).get(target)
    if p is None:
        return None
    return (
        f"| paper: {PAPER_NAMES[family]} {LABELS[method]} | {p[0]:.3f} (mean) | "
        f"{p[2]:.3f} (mean) | {p[1]:.3f} (median) | {p[3]:.3f} (median) | | |"
    )


_METHOD_TEXT = {
    "agent": "the trained agent (argmax actions)",
    "agent_sampled": "the agent with sampled actions",
    "random": "a random policy over all 13 actions (same stop rule)",
    "oracle": "a greedy oracle that sees the ground truth and moves to the neighbour of "
    "lowest true ADD (a bound no real system reaches)",
    "oracle_hand_eye": "the same oracle greedy on the true hand-eye εt",
    "model_based": "a training-free model-based baseline that moves to the neighbour of "
    "smallest predicted PnP covariance",
}


def to_markdown(rep: dict, title: str = "Evaluation report", figures: bool = True) -> str:
    """report.md from ``build_report``'s dict; ``figures`` links the three plots."""
    meta, methods = rep["meta"], rep["methods"]
    fam = meta.get("family") or meta["estimator"]
    paper_name = PAPER_NAMES.get(fam)
    head = f"# {title}: {meta['model']} ({fam}" + (
        f", paper analogue {paper_name})" if paper_name else ")"
    )
    ran = [_METHOD_TEXT[m] for m in methods if m in _METHOD_TEXT]
    lines = [
        head,
        "",
        f"{meta['episodes']} {'validation' if meta.get('validation') else 'held-out'} "
        f"episodes, evaluation key PRNGKey({meta['eval_key']}), "
        f"estimator seed {meta['estimator_seed']}. Produced by `{meta['command']}` "
        f"in {meta['seconds']:.0f} s.",
        "",
        "Methods: the initial pose alone; " + "; ".join(ran) + ".",
        "",
    ]
    for target, title in (
        ("hand_eye", "Hand-eye calibration T_C_R (single pose, Eq. 4)"),
        ("end_effector", "End-effector pose T_C_E"),
    ):
        lines += [
            f"## Table I: {title}",
            "",
            "| method | εt mean±std cm | εr mean±std ° | εt median±MAD cm | εr median±MAD ° "
            "| εt IQR-mean±std cm | εr IQR-mean±std ° |",
            "|---|---|---|---|---|---|---|",
        ]
        for m, row in methods.items():
            t, r = row[target]["et_cm"], row[target]["er_deg"]
            lines.append(
                f"| {LABELS[m]} | {_ms(t, 'mean', 'std')} | {_ms(r, 'mean', 'std')} | "
                f"{_ms(t, 'median', 'mad')} | {_ms(r, 'median', 'mad')} | "
                f"{_ms(t, 'iqr_mean', 'iqr_std')} | {_ms(r, 'iqr_mean', 'iqr_std')} |"
            )
        for m in ("initial", "agent"):
            p = _paper_row(fam, m, target)
            if p:
                lines.append(p)
        partial = {m: row["valid"] for m, row in methods.items() if row.get("valid", 1.0) < 1.0}
        if partial:
            lines += [
                "",
                "Over the valid estimates only; valid: "
                + ", ".join(f"{LABELS[m]} {100 * v:.1f} %" for m, v in partial.items())
                + " (the others 100 %).",
            ]
        lines.append("")
    if "relative_reduction" in rep:
        rr = rep["relative_reduction"]

        def ratio(key):
            if key not in rep:
                return "not run"
            v = rep[key]
            return f"**{v:.2f}**" if v is not None else "undefined (the oracle did not improve)"

        lines += [
            "## Improvement of the mean single-pose hand-eye εt over the initial pose",
            "",
            "| method | relative reduction |",
            "|---|---|",
            *[f"| {LABELS[m]} | {100 * v:+.1f} % |" for m, v in rr.items()],
            "",
            "Squeeze ratio, the share of an oracle's improvement that the agent achieves: "
            f"{ratio('squeeze_ratio')} against the ADD oracle, "
            f"{ratio('squeeze_ratio_hand_eye')} against the hand-eye oracle. Both oracles "
            "are greedy (one step of look-ahead), so an agent that plans over the episode "
            "can exceed them (ratio > 1).",
            "",
        ]
        paper = PAPER["table1"].get(fam, {})
        if "hand_eye" in paper.get("initial", {}):
            p0, p1 = paper["initial"]["hand_eye"][0], paper["agent"]["hand_eye"][0]
            lines += [f"Paper ({PAPER_NAMES[fam]}): {100 * (1 - p1 / p0):.0f} % reduction.", ""]
    lines += [
        "## Table II: AUC of the ADD-threshold curve up to 5 cm (0-100)",
        "",
        "| method | AUC |",
        "|---|---|",
        *[f"| {LABELS[m]} | {row['end_effector']['add_auc']:.2f} |" for m, row in methods.items()],
    ]
    if fam in PAPER["table2"]:
        a, b = PAPER["table2"][fam]
        lines.append(f"| paper: {PAPER_NAMES[fam]} initial → + ours | {a:.2f} → {b:.2f} |")
    lines.append("")
    mp = {m: row["multi_pose"] for m, row in methods.items() if row.get("multi_pose")}
    if mp:
        k = next(iter(mp.values()))
        lines += [
            "## Table III: multi-pose calibration (`sj.calibrate_multi`, "
            f"{k['poses_per_calibration']} poses per calibration, "
            f"{k['calibrations']} calibrations)",
            "",
            "| method | εt mean±std cm | εr mean±std ° |",
            "|---|---|---|",
            *[
                f"| {LABELS[m]} | {_ms(v['et_cm'], 'mean', 'std')} | "
                f"{_ms(v['er_deg'], 'mean', 'std')} |"
                for m, v in mp.items()
            ],
        ]
        if fam in PAPER["table3"]:
            (a0, a1), (b0, b1) = PAPER["table3"][fam]
            lines.append(
                f"| paper: {PAPER_NAMES[fam]} initial → + ours | {a0:.3f} → {b0:.3f} | "
                f"{a1:.3f} → {b1:.3f} |"
            )
        lines.append("")
    t4 = rep.get("table4")
    if t4:
        lines += [
            f"## Table IV: marker-based AX=XB calibration ({t4['viewpoints']} viewpoints per "
            f"calibration, {t4['calibrations']} calibrations)",
            "",
            "| solver | initial εt mean±std cm | initial εr mean±std ° | agent εt mean±std cm "
            "| agent εr mean±std ° | paper εt mean initial → ours cm |",
            "|---|---|---|---|---|---|",
        ]
        n4 = t4["calibrations"]

        def share(row):
            k = round(row["valid"] * n4)
            return "" if k == n4 else f" ({k}/{n4} valid)"

        for m in t4["initial"]:
            a, b = t4["initial"][m], t4["agent"][m]
            p = PAPER["table4"].get(m)
            ptxt = f"{p[0][0]:.3f} → {p[1][0]:.3f}" if p else ""
            lines.append(
                f"| {m} | {_ms(a['et_cm'], 'mean', 'std')}{share(a)} | "
                f"{_ms(a['er_deg'], 'mean', 'std')} | "
                f"{_ms(b['et_cm'], 'mean', 'std')}{share(b)} | {_ms(b['er_deg'], 'mean', 'std')} "
                f"| {ptxt} |"
            )
        lines += [
            "",
            "Statistics are over the valid calibrations; a calibration is invalid when an "
            "estimate at one of its viewpoints is invalid (marker not detected) or its "
            "motion set is degenerate.",
            "",
        ]
    if figures:
        lines += [
            "## Figures",
            "",
            "![ADD-threshold curves](add_threshold.png)",
            "",
            "![error distributions](error_distributions.png)",
            "",
            "![example trajectory](trajectory.png)",
            "",
        ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- plots


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path):
    import os

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)


def plot_add_curves(env: Env, rollouts: dict, path: Path, max_threshold: float = 0.05):
    """Paper Fig. 5: fraction of end-effector estimates with ADD below a threshold, over
    0-5 cm (left, as in the paper) and zoomed on where the curves rise (right)."""
    plt = pyplot()
    adds = {}
    for m in METHODS:
        if m in rollouts:
            st = rollouts[m] if m == "initial" else rollouts[m].final
            adds[m] = np.asarray(_errors(env, st)["add"])
    finite = np.concatenate([a[np.isfinite(a)] for a in adds.values()])
    zoom = min(max_threshold, 1.2 * float(np.percentile(finite, 99))) if finite.size else 0.05
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, hi in zip(axes, (max_threshold, zoom)):
        thr = np.linspace(0, hi, 301)
        for m, add in adds.items():
            curve = (add[None, :] <= thr[:, None]).mean(1)
            auc = float(add_auc_unchecked(jnp.asarray(add), max_threshold))
            ax.plot(thr * _CM, curve, label=f"{LABELS[m]} (AUC {auc:.2f})")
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
        et, er = _errors(env, st)["hand_eye"]
        et, er = np.asarray(et) * _CM, np.asarray(er) * _DEG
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
