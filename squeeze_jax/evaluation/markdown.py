"""report.md: the report's tables in Markdown, with the paper's numbers beside ours.

``to_markdown`` writes report.md from ``build_report``'s dict; ``rendered_section`` the
section a rendered-image report adds; ``summary_lines`` the short table ``eval.py`` prints.
"""

from __future__ import annotations

from squeeze_jax.evaluation.paper import LABELS, PAPER, PAPER_NAMES

__all__ = ["to_markdown", "rendered_section", "summary_lines", "trained_on", "PIPELINE_TEXT"]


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
    ]
    cell = meta.get("cell")
    if cell:
        w, h = cell["image_size"]
        file = cell.get("trained_with") or cell["file"]
        lines += [
            f"Cell: `{cell['name']}` (`{file}`, evaluated from `{cell['file']}`), camera "
            f"{w}x{h}, marker {cell['marker_side']:g} m: the cell the agent trained in.",
            "",
        ]
    lines += [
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


PIPELINE_TEXT = {
    "marker": "cv2.aruco detection with sub-pixel corners, then cv2.solvePnP with "
    "SOLVEPNP_IPPE_SQUARE.",
    "keypoint_cnn": "the learned two-stage keypoint network (models/keypoint_cnn) reads the 9 "
    "keypoints of the gripper's box off the RGB image, then our PnP (solvers.pnp).",
    "keypoint_cnn_tta": "the learned two-stage keypoint network (models/keypoint_cnn) reads "
    "the 9 keypoints off 16 fine windows offset by -1..+2 px and averages them (test-time "
    "shift averaging), then our PnP (solvers.pnp).",
    "keypoint_cnn_rgbd": "the keypoint network's PnP pose, refined by ICP of the gripper's "
    "model points against the depth image (small_gicp).",
}


def rendered_section(
    name: str,
    backend: str,
    color_sigma,
    trained_with: str,
    valid_initial: float,
    valid_final: float,
    video: int = 0,
    image_size=(640, 480),
) -> list[str]:
    """The lines a rendered-image report.md adds after its tables: the pipeline ``name``
    read the images with (on ``image_size`` frames, the scene's), what the agent was
    trained with (``trained_with``, see ``trained_on``), the valid estimates' shares,
    and the videos (``video`` episodes)."""
    w, h = (int(v) for v in image_size)
    extra = [
        "",
        "## Rendered pipeline",
        "",
        f"Every estimate comes from a rendered {w}x{h} image ({backend} backend, "
        f"colour noise σ {color_sigma}): {PIPELINE_TEXT.get(name, name + '.')} "
        f"The agent was trained with the {trained_with} only. Valid estimates: "
        f"{100 * valid_initial:.1f} % at the initial poses, "
        f"{100 * valid_final:.1f} % at the agent's final poses.",
    ]
    if video:
        extra += ["", f"Videos of the first {video} episodes: `videos/episode_XXX.mp4`."]
    return extra


def trained_on(cfg) -> str:
    """What the agent of environment config ``cfg`` was trained with, in words."""
    p = dict(cfg.estimator_params)
    if cfg.estimator == "distilled":
        what = "surrogate"
        if p.get("noise", 1.0) == 0 and p.get("failures", 1.0) == 0:
            what = "systematic field of the surrogate"
        reward = "" if cfg.reward == "paper" else f"; {cfg.reward} reward"
        return f"{what} distilled from the real estimator ({p['path']}{reward})"
    if cfg.estimator == "rendered":
        return f"real estimator {p['image_estimator']!r} on rendered images in the loop"
    return f"jitted {cfg.estimator!r} surrogate"


def summary_lines(rep: dict) -> str:
    """The console summary of a report: hand-eye εt / εr, AUC, stop rate and episode length
    per method, and the squeeze ratios."""
    lines = ["| method | hand-eye εt mean cm | median cm | εr mean ° | AUC | stopped | length |"]
    lines.append("|---|---|---|---|---|---|---|")
    for m, row in rep["methods"].items():
        t, r = row["hand_eye"]["et_cm"], row["hand_eye"]["er_deg"]
        lines.append(
            f"| {LABELS[m]} | {t['mean']:.3f} | {t['median']:.3f} | {r['mean']:.3f} | "
            f"{row['end_effector']['add_auc']:.2f} | "
            + (f"{row['stopped']:.2f} | {row['mean_length']:.1f} |" if "stopped" in row else "| |")
        )
    for k in ("squeeze_ratio", "squeeze_ratio_hand_eye"):
        if rep.get(k) is not None:
            lines.append(f"{k.replace('_', ' ')} {rep[k]:.2f}")
    return "\n".join(lines)
