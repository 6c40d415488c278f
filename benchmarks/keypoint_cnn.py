"""The learned keypoint estimators on freshly rendered images: errors, repeatability, speed.

    python benchmarks/keypoint_cnn.py errors          # 1000 held-out poses, both variants
    python benchmarks/keypoint_cnn.py repeatability   # 200 poses x 4 image-noise draws
    python benchmarks/keypoint_cnn.py speed           # images/s, batched
    python benchmarks/keypoint_cnn.py all --out docs/figures   # the three, as docs/perception.md
    python benchmarks/keypoint_cnn.py errors --marker  # the same poses, the plate drawn

``errors`` draws ``--poses`` initial poses in the paper's episode ranges
(``sj.sample_initial`` with key ``PRNGKey(6_000_011)``, used for nothing else; the network
was trained on the wider data-generation ranges with other seeds, see
``models/keypoint_cnn``), renders each once (RGB-D, the paper's image noise, noise keys
split from ``PRNGKey(6_100_003)``), and estimates the end-effector with ``keypoint_cnn``
(RGB) and ``keypoint_cnn_rgbd`` (the same RGB estimate refined on the same frame's depth).
It prints the end-effector and single-pose hand-eye errors (mean±std, median±MAD, P90,
P99), the gross failures (εr > 10° or εt > 5 cm among the valid estimates), the invalid
estimates, the keypoint pixel errors, beside the paper's DOPE and DenseFusion, and writes
``keypoint_cnn_failures.png`` (where in the pose box the estimate fails).

``repeatability`` renders ``--poses`` other poses (key ``PRNGKey(6_200_003)``) ``--draws``
times, changing only the image-noise key, and prints the systematic share of the error's
variance: var(per-pose mean) / (var(per-pose mean) + mean per-pose variance).

``speed`` times the jitted forward pass and the whole image -> pose estimate at batch sizes
1, 8 and 32, and the RGB-D refinement per frame.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

import squeeze_jax as sj
from squeeze_jax.calibration.single import calibrate_unchecked
from squeeze_jax.core.stats import spearman
from squeeze_jax.evaluation.surrogate_study import pose_errors
from squeeze_jax.perception import image_estimators, keypoints
from squeeze_jax.perception.render import Renderer

ERRORS_KEY, NOISE_KEY, REPEAT_KEY = 6_000_011, 6_100_003, 6_200_003
PAPER = {  # paper Sec. IV-C (docs: DESIGN §8): initial-pose numbers
    "DOPE": {"ee_t_median_cm": 1.256, "ee_r_median_deg": 5.730, "he_t": (7.528, 2.751)},
    "DenseFusion": {"ee_t_median_cm": 0.083, "ee_r_median_deg": 0.920, "he_t": (2.057, 0.653)},
}
GROSS_R_DEG, GROSS_T_CM = 10.0, 5.0


def _stats(x) -> dict:
    x = np.asarray(x, np.float64)
    if len(x) == 0:
        return {k: float("nan") for k in ("mean", "std", "median", "mad", "p90", "p99")}
    med = float(np.median(x))
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "median": med,
        "mad": float(np.median(np.abs(x - med))),
        "p90": float(np.percentile(x, 90)),
        "p99": float(np.percentile(x, 99)),
    }


def _fmt(s) -> str:
    return (
        f"{s['mean']:.3f}±{s['std']:.3f} | {s['median']:.3f}±{s['mad']:.3f} | "
        f"{s['p90']:.3f} | {s['p99']:.3f}"
    )


def _render_and_estimate(scene, q, keys, kp, rgbd, progress=True, batch=16, marker=False):
    """Render each configuration (RGB-D; with the target plate drawn on the gripper if
    ``marker``) and estimate with both variants on that frame."""
    from tqdm.auto import tqdm

    n = len(q)
    T_rgb, v_rgb = np.tile(np.eye(4), (n, 1, 1)), np.zeros(n, bool)
    T_d, v_d = np.tile(np.eye(4), (n, 1, 1)), np.zeros(n, bool)
    uv, conf, reasons = np.zeros((n, 9, 2)), np.zeros((n, 9)), [""] * n
    reasons_d = [""] * n
    with Renderer(scene, marker=marker) as r:
        bar = tqdm(total=n, desc="render + estimate", unit="frame", disable=not progress)
        for i0 in range(0, n, batch):
            idx = range(i0, min(i0 + batch, n))
            frames = [r.render(q[i], keys[i], depth=True) for i in idx]
            dets = kp.detect_batch(np.stack([f.rgb for f in frames]), scene)
            for i, f, d in zip(idx, frames, dets):
                uv[i], conf[i], reasons[i] = d.uv, d.confidence, d.reason
                T_rgb[i], v_rgb[i] = d.T_C_E, d.valid
                r_d = rgbd.refine_detection(f, scene, d)
                T_d[i], v_d[i], reasons_d[i] = r_d.T_C_E, r_d.valid, r_d.reason
                bar.update(1)
        bar.close()
    return T_rgb, v_rgb, T_d, v_d, uv, conf, (reasons, reasons_d)


def _hand_eye_errors(scene, T_C_E_hat, T_R_E):
    T_C_R = np.asarray(jax.jit(jax.vmap(calibrate_unchecked))(T_C_E_hat, T_R_E), np.float64)
    return pose_errors(T_C_R, np.asarray(scene.T_C_R, np.float64)[None])


def errors(args) -> dict:
    scene = sj.load_scene()
    s = jax.jit(lambda k: sj.sample_initial(scene, k, args.poses))(jax.random.PRNGKey(ERRORS_KEY))
    ok = np.asarray(s.ok)
    q = np.asarray(s.q, np.float64)[ok]
    T_R_E = np.asarray(s.T_R_E, np.float64)[ok]
    pose6 = np.asarray(s.pose6, np.float64)[ok]
    T_true = np.asarray(scene.T_C_R, np.float64) @ T_R_E
    keys = jax.random.split(jax.random.PRNGKey(NOISE_KEY), len(q))
    kp = keypoints.KeypointEstimator(args.weights)
    rgbd = image_estimators.RGBDKeypointEstimator(kp)
    t0 = time.time()
    T_rgb, v_rgb, T_d, v_d, uv, conf, reasons = _render_and_estimate(
        scene, q, keys, kp, rgbd, marker=args.marker
    )
    seconds = time.time() - t0
    from squeeze_jax.robot import camera

    uv_true = np.asarray(
        jax.vmap(lambda T: camera.project_unchecked(scene.K, T, scene.keypoints_E)[0])(T_true)
    )
    kp_err = np.linalg.norm(uv - uv_true, axis=-1)  # (n, 9)
    out = {"n": int(len(q)), "seconds": seconds, "marker": bool(args.marker), "variants": {}}
    print(
        f"{len(q)} held-out poses (PRNGKey({ERRORS_KEY}), paper episode ranges), one rendered "
        f"RGB-D frame each (noise PRNGKey({NOISE_KEY})"
        f"{'; the target plate drawn on the gripper' if args.marker else ''}), {seconds:.0f} s"
    )
    print()
    print("| estimator | error | mean±std | median±MAD | P90 | P99 |")
    print("|---|---|---|---|---|---|")
    for name, T, v in (("keypoint_cnn", T_rgb, v_rgb), ("keypoint_cnn_rgbd", T_d, v_d)):
        et, er = pose_errors(T, T_true)
        het, her = _hand_eye_errors(scene, T, T_R_E)
        et_cm, er_deg = et[v] * 100, np.degrees(er[v])
        het_cm, her_deg = het[v] * 100, np.degrees(her[v])
        gross = (er_deg > GROSS_R_DEG) | (et_cm > GROSS_T_CM)
        rows = {
            "end-effector εt cm": _stats(et_cm),
            "end-effector εr °": _stats(er_deg),
            "hand-eye εt cm": _stats(het_cm),
            "hand-eye εr °": _stats(her_deg),
        }
        for k, st in rows.items():
            print(f"| {name} | {k} | {_fmt(st)} |")
        out["variants"][name] = {
            "rows": rows,
            "valid": float(v.mean()),
            "gross_failures": float(gross.mean()) if v.any() else float("nan"),
            "hand_eye_mean_over_median": rows["hand-eye εt cm"]["mean"]
            / rows["hand-eye εt cm"]["median"],
            "et_cm": et * 100,
            "er_deg": np.degrees(er),
            "valid_mask": v,
        }
    print()
    print(
        "| estimator | invalid | gross failures (εr > 10° or εt > 5 cm) | EE εt median cm | "
        "EE εr median ° | hand-eye εt mean / median cm | ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, o in out["variants"].items():
        r = o["rows"]
        print(
            f"| {name} | {100 * (1 - o['valid']):.1f} % | {100 * o['gross_failures']:.1f} % | "
            f"{r['end-effector εt cm']['median']:.3f} | {r['end-effector εr °']['median']:.2f} | "
            f"{r['hand-eye εt cm']['mean']:.3f} / {r['hand-eye εt cm']['median']:.3f} | "
            f"{o['hand_eye_mean_over_median']:.2f} |"
        )
    for name, p in PAPER.items():
        m, md = p["he_t"]
        print(
            f"| paper {name} | | | {p['ee_t_median_cm']:.3f} | {p['ee_r_median_deg']:.2f} | "
            f"{m:.3f} / {md:.3f} | {m / md:.2f} |"
        )
    print()
    print("Keypoint pixel errors (keypoint_cnn, all frames; the 8 box corners and the centroid):")
    print("| keypoint | median px | P90 px | confident (used by PnP) |")
    print("|---|---|---|---|")
    used = conf >= kp.min_confidence
    for j in range(9):
        lab = "centroid" if j == 8 else f"corner {j}"
        print(
            f"| {lab} | {np.median(kp_err[:, j]):.2f} | {np.percentile(kp_err[:, j], 90):.2f} | "
            f"{100 * used[:, j].mean():.1f} % |"
        )
    print(
        f"| all | {np.median(kp_err):.2f} | {np.percentile(kp_err, 90):.2f} | "
        f"{100 * used.mean():.1f} % |"
    )
    from collections import Counter

    for name, rs, v in (
        ("keypoint_cnn", reasons[0], v_rgb),
        ("keypoint_cnn_rgbd", reasons[1], v_d),
    ):
        why = Counter(r.split(" (")[0] for r, ok in zip(rs, v) if not ok)
        if why:
            print(f"invalid {name} estimates:", dict(why))
    out["kp_err_px"] = {"median": float(np.median(kp_err)), "p90": float(np.percentile(kp_err, 90))}
    if args.out is not None:
        _plot_failures(out, pose6, Path(args.out) / "keypoint_cnn_failures.png")
    return out


def _plot_failures(out, pose6, path) -> None:
    from squeeze_jax.core.plotting import pyplot, save_figure

    plt = pyplot()
    o = out["variants"]["keypoint_cnn"]
    et, er, v = o["et_cm"], o["er_deg"], o["valid_mask"]
    gross = v & ((er > GROSS_R_DEG) | (et > GROSS_T_CM))
    fine = v & ~gross
    d = np.degrees(pose6[:, 3:])
    panels = [
        (pose6[:, 0] * 100, pose6[:, 1] * 100, "x cm", "y cm"),
        (pose6[:, 1] * 100, pose6[:, 2] * 100, "y cm", "z cm"),
        (d[:, 0], d[:, 2], "rx °", "rz °"),
        (d[:, 1], d[:, 0], "ry °", "rx °"),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(16, 4))
    for ax, (x, y, lx, ly) in zip(axes, panels):
        sc = ax.scatter(x[fine], y[fine], c=np.clip(et[fine], 0, 5), s=8, cmap="viridis", vmin=0)
        ax.scatter(x[gross], y[gross], marker="x", c="red", s=28, label="gross failure")
        ax.scatter(
            x[~v], y[~v], marker="s", facecolors="none", edgecolors="k", s=24, label="invalid"
        )
        ax.set_xlabel(lx)
        ax.set_ylabel(ly)
    fig.colorbar(sc, ax=axes[-1], label="end-effector εt cm (valid, clipped at 5)")
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(
        f"keypoint_cnn on {out['n']} held-out rendered poses: gross failures "
        f"(εr > {GROSS_R_DEG:.0f}° or εt > {GROSS_T_CM:.0f} cm) and invalid estimates"
    )
    fig.tight_layout()
    save_figure(fig, path)
    print(f"wrote {path}")


def repeatability(args) -> None:
    scene = sj.load_scene()
    s = jax.jit(lambda k: sj.sample_initial(scene, k, args.poses))(jax.random.PRNGKey(REPEAT_KEY))
    ok = np.asarray(s.ok)
    q = np.asarray(s.q, np.float64)[ok]
    T_true = np.asarray(scene.T_C_R @ s.T_R_E, np.float64)[ok]
    kp = keypoints.KeypointEstimator(args.weights)
    rgbd = image_estimators.RGBDKeypointEstimator(kp)
    runs = {"keypoint_cnn": [], "keypoint_cnn_rgbd": []}
    valid = {"keypoint_cnn": [], "keypoint_cnn_rgbd": []}
    for dkey in range(args.draws):
        keys = jax.random.split(jax.random.PRNGKey(REPEAT_KEY + 1 + dkey), len(q))
        T_rgb, v_rgb, T_d, v_d, *_ = _render_and_estimate(scene, q, keys, kp, rgbd)
        runs["keypoint_cnn"].append(T_rgb)
        runs["keypoint_cnn_rgbd"].append(T_d)
        valid["keypoint_cnn"].append(v_rgb)
        valid["keypoint_cnn_rgbd"].append(v_d)
    print(
        f"{len(q)} poses (PRNGKey({REPEAT_KEY})) x {args.draws} image-noise draws each; "
        "poses valid in every draw only"
    )
    print("| estimator | error | systematic share of variance | Spearman ρ draw 1 vs draw 2 |")
    print("|---|---|---|---|")
    for name, Ts in runs.items():
        keep = np.all(valid[name], axis=0)
        errs = [pose_errors(T[keep], T_true[keep]) for T in Ts]
        for i, k in enumerate(("εt", "εr")):
            x = np.stack([e[i] for e in errs])
            sys_var, noise_var = x.mean(0).var(), x.var(0, ddof=1).mean()
            share = sys_var / (sys_var + noise_var)
            rho = spearman(x[0], x[1])
            print(f"| {name} | {k} | {share:.2f} | {rho:.3f} |")
        print(f"({name}: {int(keep.sum())} of {len(q)} poses valid in every draw)")


def speed(args) -> None:
    scene = sj.load_scene()
    s = sj.sample_initial(scene, jax.random.PRNGKey(0), 32)
    q = np.asarray(s.q, np.float64)
    kp = keypoints.KeypointEstimator(args.weights)
    from squeeze_jax.perception import rgbd as rgbd_lib

    with Renderer(scene, marker=False) as r:
        frames = [r.render(q[i], i, depth=True) for i in range(32)]
    rgb = np.stack([f.rgb for f in frames])
    print("| batch | forward pass images/s | image -> pose (forward + PnP) images/s |")
    print("|---|---|---|")
    for b in (1, 8, 32):
        x = rgb[:b]
        kp.forward(x)
        kp.detect_batch(x, scene)  # compile both
        reps = max(1, 64 // b)
        t = time.perf_counter()
        for _ in range(reps):
            kp.forward(x)
        fwd = b * reps / (time.perf_counter() - t)
        t = time.perf_counter()
        for _ in range(reps):
            kp.detect_batch(x, scene)
        full = b * reps / (time.perf_counter() - t)
        print(f"| {b} | {fwd:.1f} | {full:.1f} |")
    dets = kp.detect_batch(rgb, scene)
    K, P = np.asarray(scene.K, np.float64), np.asarray(scene.points_E, np.float64)
    N = np.asarray(scene.normals_E, np.float64)
    good = [(f, d) for f, d in zip(frames, dets) if d.valid]
    t = time.perf_counter()
    for f, d in good:
        rgbd_lib.refine(f.depth, K, d.T_C_E, P, normals_E=N)
    dt = (time.perf_counter() - t) / max(len(good), 1)
    print(f"RGB-D refinement (small_gicp): {1000 * dt:.1f} ms per frame ({1 / dt:.1f} frames/s)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("what", choices=("errors", "repeatability", "speed", "all"))
    ap.add_argument("--poses", type=int, default=None, help="1000 (errors), 200 (repeatability)")
    ap.add_argument("--draws", type=int, default=4)
    ap.add_argument("--weights", type=Path, default=None, help="default: the shipped network")
    ap.add_argument("--out", type=Path, default=None, help="folder for the figure")
    ap.add_argument(
        "--marker", action="store_true", help="errors: draw the target plate on the gripper"
    )
    ap.add_argument("--json", type=Path, default=None, help="write the errors summary here")
    args = ap.parse_args(argv)
    todo = ("errors", "repeatability", "speed") if args.what == "all" else (args.what,)
    poses = args.poses
    for w in todo:
        args.poses = poses or (1000 if w == "errors" else 200)
        print(f"\n## {w}\n", flush=True)
        res = {"errors": errors, "repeatability": repeatability, "speed": speed}[w](args)
        if w == "errors" and args.json is not None:
            keep = {k: v for k, v in res.items() if k != "variants"}
            keep["variants"] = {
                n: {k: v for k, v in o.items() if k not in ("et_cm", "er_deg", "valid_mask")}
                for n, o in res["variants"].items()
            }
            args.json.write_text(json.dumps(keep, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
