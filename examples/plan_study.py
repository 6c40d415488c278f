"""The planning study: which poses to calibrate from, on rendered images with the real
ArUco detector, in the Gen3 Lite and UR5e cells (docs/handeye.md, "Planning the poses").

    python examples/plan_study.py --trials 50 --out docs/figures/plan_study.json

For each cell, each n in ``--poses`` and each trial, four ways of choosing n poses:

- ``random``: n of the valid candidates drawn uniformly in the cell's data box (the same
  checks as the plan: reachable, collision-free, gripper and target in view);
- ``random_tuned``: those, each tuned by the cell's agent (a rendered rollout);
- ``planned``: ``sj.plan_poses`` (2048 candidates, logdet criterion; in the Gen3 Lite
  cell with the distilled marker surrogate as its per-pose error model, ``SURROGATES``,
  unless ``--no-surrogate``);
- ``planned_tuned``: the plan, each pose tuned by the agent.

At the n final poses an image is rendered (MuJoCo, the paper's image noise) and the
marker detected with OpenCV; samples without a detection are dropped. The camera is
calibrated by every closed form (Tsai, Park, Horaud, Daniilidis, Andreff, Shah, Li;
``recorded.solve.solve_all``) and by the pixel refinement started from Park's answer;
the pixel refinement's 95 % intervals are checked against the truth. The predicted error
bar (``planning.predict_error``) of every set of poses is compared with the achieved
error; its corner noise is the pixel refinement's ``sigma_px`` on a pilot set of 64
rendered images at seeds of its own (``PILOT_SEED``), never the study's.

Seeds: trial t of n poses in cell c (its index in ``CELLS``) uses
``fold_in(fold_in(fold_in(PRNGKey(STUDY_SEED), c), n), t)``; the study seeds are used by no
training run or evaluation. The JSON is rewritten after each n of each cell, so an
interrupted study keeps what it finished; each cell may run in its own process
(``--cells ur5e --out ...``), and so may chunks of trials (``--first-trial 20 --trials
30``); ``--merge`` joins their files.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import squeeze_jax as sj
from squeeze_jax.calibration import HAND_EYE_METHODS
from squeeze_jax.calibration.pixels import camera_coverage, pad_observations, refine_pixels
from squeeze_jax.calibration.planning import (
    default_target,
    draw_candidates,
    plan_poses,
    predict_error,
)
from squeeze_jax.core.io import write_json
from squeeze_jax.evaluation import rendered
from squeeze_jax.perception.aruco import RenderedMarker
from squeeze_jax.recorded.solve import solve_all
from squeeze_jax.rl.env import make_env

CELLS = {"gen3_lite": "models/distilled/marker/agent", "ur5e": "models/ur5e_marker"}
# The planner's per-pose error model where a surrogate of the cell's own rendered marker
# pipeline exists (the Gen3 Lite's; the UR5e has none: its plan uses the pixel model alone).
SURROGATES = {"gen3_lite": "models/distilled/marker", "ur5e": None}
WAYS = ("random", "random_tuned", "planned", "planned_tuned")
STUDY_SEED = 7_300_000
PILOT_SEED = 7_200_000
N_CANDIDATES = 2048


def _random(draw, key, n):
    c = draw(key)
    idx = np.flatnonzero(np.asarray(c.valid))[:n]
    return np.asarray(c.q)[idx], np.asarray(c.pose6)[idx]


def _images(est, key, q):
    """Detections at configurations q: (T_C_A (k, 4, 4), corners (k, 4, 2), valid (k,))."""
    T_C_A, uv, ok = [], [], []
    inv_A_E = np.linalg.inv(est.T_A_E)
    for i, k in enumerate(jax.random.split(key, len(q))):
        _, det = est.estimate_one(k, q[i])
        ok.append(bool(det.valid))
        T_C_A.append(det.T_C_E @ inv_A_E if det.valid else np.eye(4))
        uv.append(np.asarray(det.uv, float) if det.valid else np.zeros((4, 2)))
    return np.asarray(T_C_A), np.asarray(uv), np.asarray(ok)


def pilot_sigma(scene, est, draw, n=64):
    """The corner noise (px per coordinate) of the rendered detector as the pixel
    refinement sees it: its ``sigma_px`` fitted on a pilot set of n images at random valid
    poses, seeds of its own (the systematic part that the fitted marker pose absorbs is
    not noise, so comparing with the nominal corners would overstate it)."""
    q, _ = _random(draw, jax.random.PRNGKey(PILOT_SEED), n)
    T_C_A, uv, ok = _images(est, jax.random.PRNGKey(PILOT_SEED + 1), q)
    T_R_E = np.asarray(sj.fk(scene, jnp.asarray(q, jnp.float32)), float)[ok]
    T_E_A, pts = default_target(scene)
    data = pad_observations([(pts, u) for u in uv[ok]], T_R_E, T_C_M=T_C_A[ok])
    K = np.asarray(scene.K, float)
    fit = refine_pixels(data, np.asarray(scene.T_R_C, float), T_E_A, K, setup="eye_to_hand")
    return float(fit.sigma_px)


def calibrate_trial(scene, T_R_E, T_C_A, uv, ok):
    """Every closed form and the pixel refinement on the valid samples; camera errors."""
    T_R_C_true = np.asarray(scene.T_R_C, float)
    T_R_E, T_C_A, uv = T_R_E[ok], T_C_A[ok], uv[ok]
    out = {"samples": int(ok.sum())}
    if ok.sum() < 3:
        return out
    T_C_R, T_E_M, valid, *_ = (np.asarray(x) for x in solve_all(T_R_E, T_C_A))
    for i, m in enumerate(HAND_EYE_METHODS):
        if not valid[i]:
            continue
        T_R_C = np.linalg.inv(T_C_R[i])
        dR = T_R_C[:3, :3].T @ T_R_C_true[:3, :3]
        out[m] = (
            float(np.linalg.norm(T_R_C[:3, 3] - T_R_C_true[:3, 3])),
            float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))),
        )
    i = list(HAND_EYE_METHODS).index("park")
    _, pts = default_target(scene)
    data = pad_observations([(pts, u) for u in uv], T_R_E, T_C_M=T_C_A)
    fit = refine_pixels(
        data, np.linalg.inv(T_C_R[i]), T_E_M[i], np.asarray(scene.K, float), setup="eye_to_hand"
    )
    if bool(fit.valid):
        T_R_C = np.asarray(fit.T_fixed)
        dR = T_R_C[:3, :3].T @ T_R_C_true[:3, :3]
        inside, _, ell = camera_coverage(fit, T_R_C_true)
        out["pixels"] = (
            float(np.linalg.norm(T_R_C[:3, 3] - T_R_C_true[:3, 3])),
            float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))),
        )
        out["pixels_inside"] = np.asarray(inside).astype(bool).tolist()
        out["pixels_ellipsoid"] = np.asarray(ell).astype(bool).tolist()
        out["pixels_sigma_px"] = float(fit.sigma_px)
    return out


def run_cell(name, policy_dir, ns, trials, progress, surrogate=None, first_trial=0):
    """Yields ``(sigma_px, results)`` after each n (the study is written as it goes).

    Trials ``first_trial .. first_trial + trials - 1`` run; a trial's poses and images
    depend on its index alone, so chunks of trials join into one study. The agent's
    rollout takes one key per chunk (``fold_in`` of ``first_trial`` past the first), so a
    chunked study is a different but equally valid draw of the tuned poses' image noise.
    """
    ci = list(CELLS).index(name)  # the cell's seed stream, whichever cells run
    policy = sj.load_policy(policy_dir)
    env = make_env(policy.config.env)
    scene = env.scene
    cell = sj.load_cell(
        Path(policy_dir) / "cell.yaml" if (Path(policy_dir) / "cell.yaml").exists() else name
    )
    ranges = cell.data_ranges
    est = RenderedMarker(scene, strict=True)

    def draw(key):
        return draw_candidates(scene, key, N_CANDIDATES, ranges)

    sigma = pilot_sigma(scene, est, draw)
    print(f"{name}: pilot corner noise {sigma:.3f} px per coordinate", flush=True)
    for n in ns:
        sets = []  # (trial, way, q, pose6)
        t0 = time.time()
        for t in range(first_trial, first_trial + trials):
            key = jax.random.fold_in(
                jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(STUDY_SEED), ci), n), t
            )
            k_r, k_p = jax.random.split(key)
            q, p6 = _random(draw, k_r, n)
            sets.append((t, "random", q, p6))
            plan = plan_poses(
                scene, n, key=k_p, ranges=ranges, sigma_px=sigma, error_model=surrogate
            )
            sets.append((t, "planned", plan.q, plan.pose6))
        print(f"{name} n={n}: {len(sets)} sets in {time.time() - t0:.0f} s", flush=True)
        # One rendered rollout tunes every start of every set of this n.
        q_all = np.concatenate([s[2] for s in sets])
        p_all = np.concatenate([s[3] for s in sets])
        k_roll = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(STUDY_SEED + 1), ci), n)
        if first_trial:
            k_roll = jax.random.fold_in(k_roll, first_trial)
        ro = rendered.rollout(
            env,
            lambda o, k: policy.act(o, k, True),
            k_roll,
            len(q_all),
            est,
            progress=progress,
            starts=(q_all, p_all),
        )
        q_final = np.asarray(ro.final.q, float)
        results = []
        at = 0
        for j, (t, way, q, _) in enumerate(sets):
            qs = {way: q, way + "_tuned": q_final[at : at + len(q)]}
            at += len(q)
            for w, qq in qs.items():
                T_R_E = np.asarray(sj.fk(scene, jnp.asarray(qq, jnp.float32)), float)
                k_img = jax.random.fold_in(
                    jax.random.fold_in(jax.random.PRNGKey(STUDY_SEED + 2), ci * 100 + n),
                    (j + 2 * first_trial) * 2 + (w != way),
                )
                T_C_A, uv, ok = _images(est, k_img, qq)
                r = calibrate_trial(scene, T_R_E, T_C_A, uv, ok)
                r.update(cell=name, n=n, trial=t, way=w)
                r["predicted_mean_m"] = (
                    predict_error(scene, T_R_E[ok], sigma_px=sigma)["position_mean_m"]
                    if ok.sum() >= 3
                    else None
                )
                results.append(r)
        print(f"{name} n={n}: done in {time.time() - t0:.0f} s", flush=True)
        yield sigma, results


def summarise(all_results) -> list[dict]:
    rows = []
    keys = sorted(
        {(r["cell"], r["n"], r["way"]) for r in all_results},
        key=lambda k: (k[0], k[1], WAYS.index(k[2])),
    )
    for cell, n, way in keys:
        rs = [r for r in all_results if (r["cell"], r["n"], r["way"]) == (cell, n, way)]
        row = {"cell": cell, "n": n, "way": way, "trials": len(rs)}
        for m in (*HAND_EYE_METHODS, "pixels"):
            e = np.array([r[m] for r in rs if m in r])
            row[m] = (
                None
                if len(e) == 0
                else {
                    "mean_mm": float(1e3 * e[:, 0].mean()),
                    "mean_deg": float(np.degrees(e[:, 1]).mean()),
                    "solved": int(len(e)),
                }
            )
        ins = np.array([r["pixels_inside"] for r in rs if "pixels_inside" in r])
        ell = np.array([r["pixels_ellipsoid"] for r in rs if "pixels_ellipsoid" in r])
        if len(ins):
            row["coverage_per_axis"] = (100 * ins.mean(0)).round(1).tolist()
            row["coverage_ellipsoid"] = (100 * ell.mean(0)).round(1).tolist()
        pred = np.array(
            [r["predicted_mean_m"] for r in rs if r.get("predicted_mean_m") and "pixels" in r]
        )
        ach = np.array([r["pixels"][0] for r in rs if r.get("predicted_mean_m") and "pixels" in r])
        if len(pred):
            row["predicted_mean_mm"] = float(1e3 * pred.mean())
            row["achieved_over_predicted"] = float(ach.mean() / pred.mean())
        rows.append(row)
    return rows


def print_table(summary) -> None:
    for row in summary:
        px = row["pixels"]
        solved = [m for m in HAND_EYE_METHODS if row[m]]
        best = min(solved, key=lambda m: row[m]["mean_mm"]) if solved else None
        closed = (
            f"best closed form {best} {row[best]['mean_mm']:6.2f} mm" if best else "no closed form"
        )
        mm, deg = (px["mean_mm"], px["mean_deg"]) if px else (float("nan"), float("nan"))
        cov, ell = row.get("coverage_per_axis"), row.get("coverage_ellipsoid")
        ratio = row.get("achieved_over_predicted", float("nan"))
        print(
            f"{row['cell']:10s} n={row['n']:2d} {row['way']:14s} pixels {mm:6.2f} mm "
            f"{deg:5.3f} deg  {closed}  coverage {cov} ell {ell} achieved/predicted {ratio:.2f}"
        )


def markdown_table(summary) -> str:
    """The docs' table: per cell, n and way, the mean camera position error (mm) of each
    solver and of the pixel refinement, its coverage and achieved / predicted error."""
    heads = [
        "cell",
        "n",
        "poses",
        *HAND_EYE_METHODS,
        "pixels mm",
        "pixels °",
        "per-axis coverage %",
        "ellipsoid %",
        "achieved / predicted",
    ]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for row in summary:
        px = row["pixels"]
        cells = [row["cell"], str(row["n"]), row["way"].replace("_", " ")]
        cells += [f"{row[m]['mean_mm']:.1f}" if row[m] else "-" for m in HAND_EYE_METHODS]
        cells += [f"{px['mean_mm']:.2f}", f"{px['mean_deg']:.3f}"] if px else ["-", "-"]
        cov = row.get("coverage_per_axis")
        cells.append(f"{min(cov):.0f}-{max(cov):.0f}" if cov else "-")
        ell = row.get("coverage_ellipsoid")
        cells.append(f"{ell[0]:.0f} / {ell[1]:.0f}" if ell else "-")
        r = row.get("achieved_over_predicted")
        cells.append(f"{r:.2f}" if r is not None else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(summary, path) -> None:
    """Mean camera position error of the pixel refinement against n, one panel per cell."""
    from squeeze_jax.core.plotting import pyplot, save_figure

    plt = pyplot()
    cells = sorted({r["cell"] for r in summary})
    fig, axes = plt.subplots(1, len(cells), figsize=(5.5 * len(cells), 4), squeeze=False)
    for ax, cell in zip(axes[0], cells, strict=True):
        for way in WAYS:
            rows = [r for r in summary if r["cell"] == cell and r["way"] == way and r["pixels"]]
            if rows:
                ax.plot(
                    [r["n"] for r in rows], [r["pixels"]["mean_mm"] for r in rows], "o-", label=way
                )
        ax.set_title(f"{cell}: pixel refinement, rendered images")
        ax.set_xlabel("poses n")
        ax.set_ylabel("mean camera position error (mm)")
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, close=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument(
        "--first-trial",
        type=int,
        default=0,
        help="index of the first trial (run a study in chunks and --merge them)",
    )
    ap.add_argument("--poses", type=int, nargs="+", default=[5, 8, 12, 20])
    ap.add_argument("--cells", nargs="+", default=list(CELLS), choices=list(CELLS))
    ap.add_argument("--out", type=Path, default=Path("docs/figures/plan_study.json"))
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--no-surrogate", action="store_true", help="plan with the pixel model alone everywhere"
    )
    ap.add_argument(
        "--merge", type=Path, nargs="+", default=None, help="join these study files into --out"
    )
    args = ap.parse_args(argv)
    t0 = time.time()
    if args.merge:
        docs = [json.loads(p.read_text()) for p in args.merge]
        seen = [(r["cell"], r["n"], r["trial"], r["way"]) for d in docs for r in d["results"]]
        if len(set(seen)) != len(seen):
            ap.error("the files to --merge hold the same trial twice (overlapping chunks)")
        doc = {
            "command": " + ".join(d["command"] for d in docs),
            "cells": {k: v for d in docs for k, v in d["cells"].items()},
            "results": [r for d in docs for r in d["results"]],
            "seconds": sum(d["seconds"] for d in docs),
        }
        doc["summary"] = summarise(doc["results"])
        write_json(args.out, doc)
        plot(doc["summary"], args.out.with_suffix(".png"))
        print_table(doc["summary"])
        print(markdown_table(doc["summary"]))
        print(f"wrote {args.out} and {args.out.with_suffix('.png')}")
        return 0
    cmd = sys.argv[1:] if argv is None else list(argv)
    doc = {"command": "python examples/plan_study.py " + " ".join(cmd), "cells": {}}
    all_results = []
    for name in args.cells:
        sur = None if args.no_surrogate else SURROGATES[name]
        for sigma, results in run_cell(
            name, CELLS[name], args.poses, args.trials, not args.no_progress, sur, args.first_trial
        ):
            doc["cells"][name] = {"sigma_px": sigma, "policy": CELLS[name], "error_model": sur}
            all_results += results
            doc["summary"] = summarise(all_results)
            doc["results"] = all_results
            doc["seconds"] = time.time() - t0
            write_json(args.out, doc)
    print_table(doc["summary"])
    plot(doc["summary"], args.out.with_suffix(".png"))
    print(f"wrote {args.out} in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
