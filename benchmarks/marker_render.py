"""The rendered ArUco pipeline: its match to the jitted marker surrogate, and render speed.

    python benchmarks/marker_render.py compare --out docs/figures   # 1000 poses, ~2 min
    python benchmarks/marker_render.py speed                        # 100 frames at 640x480
    python benchmarks/marker_render.py repeatability                # noise vs systematic

``compare`` renders ``--poses`` initial poses (key PRNGKey(3_000_017), used for nothing
else), runs cv2.aruco + IPPE_SQUARE on each frame, and estimates the same poses with the
jitted ``marker`` surrogate: medians, IQRs, Spearman rank correlation of the per-pose
end-effector errors, corner statistics, and a scatter plot (``marker_render_vs_surrogate.png``).

``speed`` times 100 frames (RGB + depth) with ``perception.render.Renderer`` and, side by
side, with the stock ``mujoco.Renderer`` at its defaults (shadows and reflections on), the
renderer a user would otherwise reach for; it prints the ratio, and the time of the whole
estimate (render + noise + detection + PnP) per frame.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

# The stock mujoco.Renderer reads MUJOCO_GL when mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import squeeze_jax as sj  # noqa: E402
from squeeze_jax import estimators  # noqa: E402
from squeeze_jax.core import io  # noqa: E402
from squeeze_jax.core.stats import spearman  # noqa: E402
from squeeze_jax.evaluation import surrogate_study  # noqa: E402
from squeeze_jax.perception import aruco, render  # noqa: E402


def compare(args) -> None:
    scene = sj.load_scene()
    t0 = time.perf_counter()
    params = estimators.PAPER_LEVEL_MARKER if args.paper_level else {}
    if params:
        print(f"surrogate with PAPER_LEVEL_MARKER {params}")
    est = estimators.make("marker", **params)
    c = surrogate_study.compare_surrogate(scene, args.poses, estimator=est, draws=args.draws)
    b = c["both"]
    print(
        f"{c['n']} initial poses (key PRNGKey(3000017)); valid: render "
        f"{c['valid_render']:.3f}, surrogate {c['valid_surrogate']:.3f}; "
        f"{time.perf_counter() - t0:.0f} s"
    )
    print(
        "| end-effector error | rendered median (IQR) | surrogate median (IQR) | "
        "surrogate / rendered | Spearman ρ (one draw) | ρ (surrogate mean of draws) |"
    )
    print("|---|---|---|---|---|---|")
    for k, scale, unit in (("et", 100.0, "cm"), ("er", 180 / np.pi, "°")):
        mr, ms = c[f"{k}_median_render"] * scale, c[f"{k}_median_surrogate"] * scale
        print(
            f"| {'εt' if k == 'et' else 'εr'} {unit} | "
            f"{mr:.4f} ({c[f'{k}_iqr_render'] * scale:.4f}) | "
            f"{ms:.4f} ({c[f'{k}_iqr_surrogate'] * scale:.4f}) | {ms / mr:.2f} | "
            f"{c[f'{k}_spearman']:.3f} | {c[f'{k}_spearman_expected']:.3f} |"
        )
    print(
        f"corner error rms per axis: rendered {c['corner_rms_render_px']:.3f} px "
        f"(mean {np.round(c['corner_bias_render_px'], 3).tolist()} px), surrogate "
        f"{c.get('corner_rms_surrogate_px', float('nan')):.3f} px; "
        f"{int(b.sum())} poses valid in both"
    )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        surrogate_study.plot_comparison(c, out / "marker_render_vs_surrogate.png")
        summary = {k: v for k, v in c.items() if not isinstance(v, np.ndarray)}
        summary["corner_bias_render_px"] = np.asarray(c["corner_bias_render_px"]).tolist()
        io.write_text(out / "marker_render_vs_surrogate.json", json.dumps(summary, indent=2))
        print(f"wrote {out / 'marker_render_vs_surrogate.png'} and .json")


def repeatability(args) -> None:
    """How much of each pipeline's per-pose error repeats when only the noise changes."""
    scene = sj.load_scene()
    s = sj.sample_initial(scene, jax.random.PRNGKey(4_000_037), args.poses)
    ok = np.asarray(s.ok)
    q, T_true = np.asarray(s.q)[ok], np.asarray(scene.T_C_R @ s.T_R_E)[ok]
    rm = aruco.RenderedMarker(scene, strict=True)
    sur = estimators.make("marker")
    f = jax.jit(lambda k, qq: sur(k, scene, qq))
    runs = {
        "rendered": [rm.details(jax.random.PRNGKey(100 + d), q)[2] for d in range(args.draws)],
        "surrogate": [np.asarray(f(jax.random.PRNGKey(200 + d), q)[0]) for d in range(args.draws)],
    }
    rm.close()
    print(f"{len(q)} poses (key PRNGKey(4000037)) x {args.draws} noise draws each")
    print("| pipeline | error | systematic share of variance | Spearman ρ draw 1 vs draw 2 |")
    print("|---|---|---|---|")
    means = {}
    for name, Ts in runs.items():
        errs = [surrogate_study.pose_errors(T, T_true) for T in Ts]
        for i, k in enumerate(("εt", "εr")):
            x = np.stack([e[i] for e in errs])
            sys_var, noise_var = x.mean(0).var(), x.var(0, ddof=1).mean()
            means[name, k] = x.mean(0)
            share = sys_var / (sys_var + noise_var)
            rho = spearman(x[0], x[1])
            print(f"| {name} | {k} | {share:.2f} | {rho:.3f} |")
    for k in ("εt", "εr"):
        rho = spearman(means["rendered", k], means["surrogate", k])
        print(f"{k}: Spearman ρ of the per-pose means, rendered vs surrogate: {rho:.3f}")


def speed(args) -> None:
    import mujoco

    scene = sj.load_scene()
    s = sj.sample_initial(scene, jax.random.PRNGKey(0), 20)
    qs = np.asarray(s.q)
    n = args.frames
    r = render.Renderer(scene)
    r.render(qs[0])  # warm up
    t = time.perf_counter()
    for i in range(n):
        r.render(qs[i % len(qs)], depth=True)
    ours = time.perf_counter() - t
    t = time.perf_counter()
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    for i in range(n):
        f = r.render(qs[i % len(qs)], keys[i], depth=False)
        aruco.marker_from_image(f.rgb, scene.K)
    pipeline = time.perf_counter() - t
    r.close()
    m = scene.mj_model
    d = mujoco.MjData(m)
    stock = mujoco.Renderer(m, 480, 640)
    stock.update_scene(d, camera="realsense")
    stock.render()
    t = time.perf_counter()
    for i in range(n):
        d.qpos[:6] = qs[i % len(qs)]
        mujoco.mj_kinematics(m, d)
        stock.update_scene(d, camera="realsense")
        stock.render()
        stock.enable_depth_rendering()
        stock.render()
        stock.disable_depth_rendering()
    base = time.perf_counter() - t
    stock.close()
    print(f"{n} frames at 640x480, RGB + depth, backend {r.backend}:")
    print("| renderer | s per 100 frames | frames/s |")
    print("|---|---|---|")
    print(
        f"| squeeze_jax.perception.render.Renderer (no shadows/reflections, 4x MSAA) | "
        f"{ours / n * 100:.2f} | {n / ours:.1f} |"
    )
    print(
        f"| mujoco.Renderer defaults (shadows, reflections; RGB and depth passes) | "
        f"{base / n * 100:.2f} | {n / base:.1f} |"
    )
    print(
        f"ratio: ours is {base / ours:.1f}x faster; the whole estimate (render RGB + noise + "
        f"cv2.aruco + solvePnP) takes {pipeline / n * 1000:.0f} ms per frame"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare", help="rendered pipeline vs jitted surrogate")
    c.add_argument("--poses", type=int, default=1000)
    c.add_argument("--draws", type=int, default=16, help="surrogate draws per pose")
    c.add_argument("--out", help="write the scatter plot and a JSON summary here")
    c.add_argument(
        "--paper-level",
        action="store_true",
        help="compare the earlier paper-matched surrogate (estimators.PAPER_LEVEL_MARKER)",
    )
    rp = sub.add_parser("repeatability", help="systematic vs noise share of each error")
    rp.add_argument("--poses", type=int, default=200)
    rp.add_argument("--draws", type=int, default=4)
    sp = sub.add_parser("speed", help="frames per second")
    sp.add_argument("--frames", type=int, default=100)
    args = ap.parse_args(argv)
    {"compare": compare, "speed": speed, "repeatability": repeatability}[args.cmd](args)


if __name__ == "__main__":
    main()
