"""Estimator surrogates: error levels, the paper's Fig. 3 / Fig. 4 analogues, the share of
systematic error, and speed against OpenCV.

    python benchmarks/estimators.py medians            # Table: medians vs the paper (1000 poses)
    python benchmarks/estimators.py figures --out docs/figures
    python benchmarks/estimators.py variance           # systematic vs noise share
    python benchmarks/estimators.py speed              # estimates/s vs a cv2.solvePnP loop
    python benchmarks/estimators.py all --out docs/figures

Initial poses are drawn with the tuning key ``PRNGKey(TUNING_SEED)``; evaluation uses other
seeds. End-effector errors are those of T_C_E (εt in cm, εr in degrees, as in the paper).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np

import squeeze_jax as sj
from squeeze_jax import estimators, geometry

TUNING_SEED = 20_250_001
FAMILIES = ("depth", "keypoint", "zero_shot", "marker")
# Paper, initial-pose end-effector medians (DESIGN §8): (εt cm, εr deg).
PAPER = {
    "depth": ("DenseFusion", 0.083, 0.920),
    "keypoint": ("DOPE", 1.256, 5.730),
    "zero_shot": ("FoundationPose", 0.416, 4.715),
    "marker": ("ArUco", 0.689, 0.892),
}


def initial_poses(scene, n: int, seed: int = TUNING_SEED):
    return jax.jit(lambda k: sj.sample_initial(scene, k, n))(jax.random.PRNGKey(seed))


def _errors(scene, est, key, q, T_R_E):
    T, valid = jax.jit(lambda k, qq: est(k, scene, qq))(key, q)
    et, er = sj.pose_error(scene.T_C_R @ T_R_E, T)
    return np.asarray(et) * 100, np.degrees(np.asarray(er)), np.asarray(valid)


# ----------------------------------------------------------------------------- medians


def medians(scene, n: int = 1000, seed: int = 0):
    s = initial_poses(scene, n)
    rows = {}
    print(
        f"End-effector (T_C_E) error at {n} initial poses (tuning key {TUNING_SEED}), "
        f"estimator seed {seed}"
    )
    print("| family | paper | valid | εt median cm (paper) | ratio | εr median ° (paper) | ratio |")
    print("|---|---|---|---|---|---|---|")
    for name in FAMILIES:
        est = estimators.make(name, seed=seed)
        et, er, v = _errors(scene, est, jax.random.PRNGKey(1), s.q, s.T_R_E)
        paper, pt, pr = PAPER[name]
        mt, mr = float(np.median(et[v])), float(np.median(er[v]))
        rows[name] = {
            "valid": float(v.mean()),
            "et_median_cm": mt,
            "er_median_deg": mr,
            "et_mean_cm": float(et[v].mean()),
            "er_mean_deg": float(er[v].mean()),
            "paper_et_median_cm": pt,
            "paper_er_median_deg": pr,
        }
        print(
            f"| {name} | {paper} | {v.mean():.3f} | {mt:.3f} ({pt:.3f}) | {mt / pt:.2f} | "
            f"{mr:.3f} ({pr:.3f}) | {mr / pr:.2f} |"
        )
    return rows


# ----------------------------------------------------------------------------- figures


def _grid_q(scene, pose6):
    T = sj.se3.from_pose6(jnp.asarray(pose6, jnp.float32))
    res = jax.jit(lambda T: sj.ik(scene, scene.q_home, T, full_output=True))(T)
    ok = np.asarray(res.ok & sj.validity.validity(scene, res.q).valid)
    return res.q, ok


def _mean_add(scene, est, q, repeats: int = 8):
    """Mean ADD (cm) over ``repeats`` noise keys per configuration; NaN where invalid."""
    T_C_E = scene.T_C_R @ sj.fk(scene, q)

    @jax.jit
    def one(k):
        T, v = est(k, scene, q)
        d = sj.add(scene.points_E, T_C_E, T, with_valid=True)[0]
        return jnp.where(v, d, jnp.nan)

    adds = np.stack([np.asarray(one(jax.random.PRNGKey(100 + r))) for r in range(repeats)])
    return np.nanmean(adds, axis=0) * 100


def figures(scene, out: Path, seed: int = 0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    deg = np.pi / 180
    # Fig. 3 analogue: positions (0.01 m grid) at rpy (0, 180°, 0); orientations (2° grid).
    xs, ys = np.arange(0.20, 0.3001, 0.01), np.arange(-0.20, 0.2001, 0.01)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pos = np.stack([X, Y, np.full_like(X, 0.25), 0 * X, np.full_like(X, np.pi), 0 * X], -1)
    rxs, rys = np.arange(-20, 20.1, 2.0), np.arange(160, 200.1, 2.0)
    RX, RY = np.meshgrid(rxs, rys, indexing="ij")
    ori = np.stack(
        [np.full_like(RX, 0.25), 0 * RX, np.full_like(RX, 0.25), RX * deg, RY * deg, 0 * RX], -1
    )
    q_pos, ok_pos = _grid_q(scene, pos.reshape(-1, 6))
    q_ori, ok_ori = _grid_q(scene, ori.reshape(-1, 6))
    fig, axes = plt.subplots(2, len(FAMILIES), figsize=(4.2 * len(FAMILIES), 7.5))
    for j, name in enumerate(FAMILIES):
        est = estimators.make(name, seed=seed)
        for i, (q, ok, shape, ext, lab) in enumerate(
            [
                (q_pos, ok_pos, X.shape, [ys[0], ys[-1], xs[0], xs[-1]], ("y [m]", "x [m]")),
                (q_ori, ok_ori, RX.shape, [rys[0], rys[-1], rxs[0], rxs[-1]], ("ry [°]", "rx [°]")),
            ]
        ):
            a = np.where(ok, _mean_add(scene, est, q), np.nan).reshape(shape)
            ax = axes[i, j]
            im = ax.imshow(a, origin="lower", extent=ext, aspect="auto", cmap="viridis")
            ax.set_xlabel(lab[0])
            ax.set_ylabel(lab[1])
            ax.set_title(
                f"{name}: ADD [cm]" + (" (position grid)" if i == 0 else " (rotation grid)")
            )
            fig.colorbar(im, ax=ax)
    fig.suptitle(
        "Fig. 3 analogue: estimator ADD across end-effector poses "
        f"(mean of 8 noise draws, estimator seed {seed})"
    )
    fig.tight_layout()
    fig.savefig(out / "fig3_error_fields.png", dpi=110)
    plt.close(fig)

    # Fig. 4a analogue: noise on one keypoint at a time (others exact), PnP, ADD.
    s = initial_poses(scene, 64)
    T_C_E = scene.T_C_R @ s.T_R_E
    uv, _ = sj.camera.project(scene.K, T_C_E, scene.keypoints_E)
    sigmas = np.arange(0, 21, 2.0)
    pnp = jax.jit(lambda u: geometry.pnp(scene.K, scene.keypoints_E, u, max_rms_px=1e9))
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    names = [f"corner {k}" for k in range(8)] + ["centroid"]
    for k in range(9):
        curve = []
        for sg in sigmas:
            n = jax.random.normal(jax.random.PRNGKey(int(sg * 10) + k), uv.shape)
            mask = jnp.zeros((9, 1)).at[k].set(1.0)
            T, v = pnp(uv + sg * n * mask)
            d = np.asarray(sj.add(scene.points_E, T_C_E, T, with_valid=True)[0])
            curve.append(np.mean(d[np.asarray(v)]) * 100)
        axs[0].plot(sigmas, curve, marker="o", ms=3, label=names[k])
    axs[0].set_xlabel("pixel noise std on one keypoint [px]")
    axs[0].set_ylabel("mean ADD [cm]")
    axs[0].set_title("Fig. 4a analogue: keypoint noise -> ADD (PnP)")
    axs[0].legend(fontsize=7, ncol=2)
    # Fig. 4b analogue: depth bias -> ADD through registration.
    biases = np.linspace(0, 0.02, 11)
    curve = []
    for b in biases:
        est = estimators.make(
            "depth", seed=seed, depth_bias_m=float(b), rot_bias_deg=0.0, trans_bias_m=0.0
        )
        T, v = jax.jit(lambda k: est(k, scene, s.q))(jax.random.PRNGKey(5))
        d = np.asarray(sj.add(scene.points_E, T_C_E, T, with_valid=True)[0])
        curve.append(np.mean(d[np.asarray(v)]) * 100)
    axs[1].plot(biases * 100, curve, marker="o")
    axs[1].set_xlabel("depth bias at 1 m, normal incidence [cm]")
    axs[1].set_ylabel("mean ADD [cm]")
    axs[1].set_title("Fig. 4b analogue: depth bias -> ADD (registration)")
    fig.tight_layout()
    fig.savefig(out / "fig4_noise_response.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'fig3_error_fields.png'} and {out / 'fig4_noise_response.png'}")


# ----------------------------------------------------------------------------- variance


def variance(scene, n: int = 200, repeats: int = 16, seed: int = 0):
    """Split the variance of ADD across (pose, noise draw) into a systematic part (the
    variance across poses of the per-pose mean) and a noise part (the mean per-pose variance
    over draws), with the finite-repeat correction of the first."""
    s = initial_poses(scene, n)
    print(f"ADD variance across {n} poses x {repeats} noise draws (estimator seed {seed})")
    print("| family | mean ADD cm | systematic share | noise share |")
    print("|---|---|---|---|")
    out = {}
    for name in FAMILIES:
        est = estimators.make(name, seed=seed)
        T_C_E = scene.T_C_R @ s.T_R_E

        @jax.jit
        def one(k, est=est, T_C_E=T_C_E):
            T, v = est(k, scene, s.q)
            return sj.add(scene.points_E, T_C_E, T, with_valid=True)[0], v

        res = [one(jax.random.PRNGKey(1000 + r)) for r in range(repeats)]
        A = np.stack([np.asarray(a) for a, _ in res]) * 100  # (repeats, n) cm
        V = np.stack([np.asarray(v) for _, v in res]).all(axis=0)
        A = A[:, V]
        noise = A.var(axis=0, ddof=1).mean()
        systematic = max(A.mean(axis=0).var(ddof=1) - noise / repeats, 0.0)
        tot = systematic + noise
        out[name] = {"systematic": systematic / tot, "noise": noise / tot}
        print(f"| {name} | {A.mean():.3f} | {systematic / tot:.2f} | {noise / tot:.2f} |")
    return out


# ----------------------------------------------------------------------------- speed


def _time(fn, reps=5):
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def speed(scene, n: int = 1024, seed: int = 0):
    s = initial_poses(scene, n)
    K = np.asarray(scene.K, np.float64)
    print(
        f"Estimates per second at batch {n} (after compilation), jax on "
        f"{jax.devices()[0].platform}; OpenCV loop on the same measurements"
    )
    print("| family | ours batched | OpenCV / numpy loop | ratio |")
    print("|---|---|---|---|")
    for name in FAMILIES:
        est = estimators.make(name, seed=seed)
        key = jax.random.PRNGKey(3)
        f = jax.jit(lambda k, q, est=est: est(k, scene, q))
        t_ours = _time(lambda: jax.block_until_ready(f(key, s.q)))
        m = jax.tree_util.tree_map(np.asarray, est.measurements(key, scene, s.q))
        if name == "keypoint":
            P = np.asarray(scene.keypoints_E, np.float64)

            def loop(m=m, P=P):
                for i in range(n):
                    w = m["weights"][i] > 0
                    cv2.solvePnP(
                        P[w],
                        m["uv"][i][w].astype(np.float64),
                        K,
                        None,
                        flags=cv2.SOLVEPNP_ITERATIVE,
                    )

            alt = "cv2.solvePnP ITERATIVE"
        elif name == "marker":
            P = estimators.marker_corners(est.params.side_m)

            def loop(m=m, P=P):
                for i in range(n):
                    cv2.solvePnP(
                        P, m["uv"][i].astype(np.float64), K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
                    )

            alt = "cv2.solvePnP IPPE_SQUARE"
        elif name == "depth":
            P = np.asarray(scene.points_E, np.float64)

            def loop(m=m, P=P):
                for i in range(n):
                    w = m["weights"][i]
                    Q = m["points_C"][i].astype(np.float64)
                    pm, qm = (w @ P) / w.sum(), (w @ Q) / w.sum()
                    H = ((P - pm) * w[:, None]).T @ (Q - qm)
                    U, _, Vt = np.linalg.svd(H)
                    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
                    _ = Vt.T @ D @ U.T

            alt = "numpy SVD (Kabsch)"
        else:
            print(f"| {name} | {n / t_ours:,.0f} | (no solver to compare) | |")
            continue
        t_alt = _time(loop, reps=2)
        print(f"| {name} | {n / t_ours:,.0f} | {n / t_alt:,.0f} ({alt}) | {t_alt / t_ours:.1f}x |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("what", choices=["medians", "figures", "variance", "speed", "all"])
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    ap.add_argument("--seed", type=int, default=0, help="estimator seed (network instance)")
    ap.add_argument("--poses", type=int, default=1000, help="poses for the medians table")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args()
    scene = sj.load_scene()
    result = {}
    if args.what in ("medians", "all"):
        result["medians"] = medians(scene, args.poses, args.seed)
    if args.what in ("variance", "all"):
        result["variance"] = variance(scene, seed=args.seed)
    if args.what in ("speed", "all"):
        speed(scene, seed=args.seed)
    if args.what in ("figures", "all"):
        figures(scene, args.out, args.seed)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=float))


if __name__ == "__main__":
    main()
