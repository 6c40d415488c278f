"""The rendered ArUco pipeline against the jitted ``marker`` surrogate, pose by pose.

A validation study of the surrogate (docs/rendering.md, ``benchmarks/marker_render.py
compare``): the same initial poses are rendered and estimated by the real pipeline
(``perception.aruco.RenderedMarker``: cv2.aruco + IPPE_SQUARE PnP) and estimated by the
surrogate, once and over several draws. ``compare_surrogate`` gives the per-pose
end-effector errors of both, their medians, IQRs and Spearman rank correlations
(``core.stats.spearman``) and corner statistics; ``plot_comparison`` draws them.

Example::

    import squeeze_jax as sj
    from squeeze_jax.evaluation import surrogate_study
    c = surrogate_study.compare_surrogate(sj.load_scene(), n=100, progress=False)
    c["et_spearman"], c["et_median_render"], c["et_median_surrogate"]
"""

from __future__ import annotations

import jax
import numpy as np

from squeeze_jax import estimators
from squeeze_jax.core.plotting import pyplot, save_figure
from squeeze_jax.core.stats import spearman
from squeeze_jax.perception.aruco import RenderedMarker, true_marker_corners_px
from squeeze_jax.robot import sampling
from squeeze_jax.robot.scene import Scene

__all__ = ["compare_surrogate", "plot_comparison", "pose_errors"]


def pose_errors(T, T_true):
    """End-effector errors of poses ``T`` against ``T_true`` (..., 4, 4), numpy float64:
    (εt m, εr rad, the angle of ``R^T R_true``)."""
    et = np.linalg.norm(T[..., :3, 3] - T_true[..., :3, 3], axis=-1)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2) @ T_true[..., :3, :3]
    c = np.clip((np.trace(Rt, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return et, np.arccos(c)


def compare_surrogate(
    scene: Scene,
    n: int = 1000,
    key=None,
    *,
    estimator=None,
    draws: int = 16,
    progress: bool = True,
) -> dict:
    """The rendered pipeline against the jitted ``marker`` surrogate on the same poses.

    ``n`` initial poses (``sj.sample_initial`` with ``key``; default PRNGKey(3_000_017), a
    key used for nothing else) are rendered and estimated once, and estimated by the
    surrogate (``estimator``, default ``estimators.make("marker")``) once and ``draws``
    times. Returns per-pose end-effector errors (m, rad) of both, their medians and IQRs,
    the rank correlation of the two single draws and of the render against the
    surrogate's mean over draws (its expected error at that pose), and corner statistics.
    """
    key = jax.random.PRNGKey(3_000_017) if key is None else key
    est = estimator if estimator is not None else estimators.make("marker")
    k_pose, k_render, k_sur = jax.random.split(key, 3)
    s = jax.jit(lambda k: sampling.sample_initial(scene, k, n))(k_pose)
    ok = np.asarray(s.ok)
    q = np.asarray(s.q)[ok]
    T_true = np.asarray(scene.T_C_R @ s.T_R_E)[ok]
    rm = RenderedMarker(scene, strict=True)
    keys = jax.random.split(k_render, len(q))
    it = range(len(q))
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="render + detect", unit="frame")
    T_r, v_r, C = np.empty((len(q), 4, 4)), np.empty(len(q), bool), np.empty((len(q), 4, 2))
    for i in it:
        _, d = rm.estimate_one(keys[i], q[i])  # T_C_E: the nominal mounting (T_A_E)
        T_r[i] = d.T_C_E
        v_r[i], C[i] = d.valid, d.uv
    rm.close()
    f = jax.jit(lambda k, qq: est(k, scene, qq))
    qj = jax.numpy.asarray(q)
    T_s, v_s = (np.asarray(x) for x in f(k_sur, qj))
    draws_out = [f(k, qj) for k in jax.random.split(k_sur, draws)]
    T_d = np.stack([np.asarray(T) for T, _ in draws_out])
    v_d = np.stack([np.asarray(v) for _, v in draws_out])
    et_r, er_r = pose_errors(T_r, T_true)
    et_s, er_s = pose_errors(T_s, T_true)
    et_d, er_d = pose_errors(T_d, T_true[None])
    both = v_r & v_s & v_d.all(0)
    uv, cos_view = true_marker_corners_px(scene, q)
    dr = (C - uv)[v_r]
    m = est.measurements(k_sur, scene, qj) if hasattr(est, "measurements") else None
    out = {
        "n": int(len(q)),
        "valid_render": float(v_r.mean()),
        "valid_surrogate": float(v_s.mean()),
        "both": both,
        "et_render": et_r,
        "er_render": er_r,
        "et_surrogate": et_s,
        "er_surrogate": er_s,
        "et_surrogate_mean": et_d.mean(0),
        "er_surrogate_mean": er_d.mean(0),
        "corner_rms_render_px": float(np.sqrt(np.mean(dr**2))),
        "corner_bias_render_px": np.mean(dr, axis=(0, 1)),
        "cos_view": cos_view,
    }
    if m is not None and "uv" in m:
        out["corner_rms_surrogate_px"] = float(np.sqrt(np.mean((np.asarray(m["uv"]) - uv) ** 2)))
    for k in ("et", "er"):
        r, s_ = out[f"{k}_render"][both], out[f"{k}_surrogate"][both]
        out[f"{k}_median_render"] = float(np.median(r))
        out[f"{k}_median_surrogate"] = float(np.median(s_))
        out[f"{k}_iqr_render"] = float(np.subtract(*np.percentile(r, [75, 25])))
        out[f"{k}_iqr_surrogate"] = float(np.subtract(*np.percentile(s_, [75, 25])))
        out[f"{k}_spearman"] = spearman(r, s_)
        out[f"{k}_spearman_expected"] = spearman(r, out[f"{k}_surrogate_mean"][both])
    return out


def plot_comparison(cmp: dict, path) -> None:
    """Scatter of rendered vs surrogate end-effector errors (εt cm, εr °) per pose."""
    plt = pyplot()
    b = cmp["both"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    for ax, k, scale, unit in ((axes[0], "et", 100.0, "cm"), (axes[1], "er", 180 / np.pi, "°")):
        r, s = cmp[f"{k}_render"][b] * scale, cmp[f"{k}_surrogate"][b] * scale
        ax.scatter(r, s, s=6, alpha=0.5, label="one surrogate draw")
        ax.scatter(
            r,
            cmp[f"{k}_surrogate_mean"][b] * scale,
            s=6,
            alpha=0.5,
            label="surrogate mean of draws",
        )
        hi = float(np.percentile(np.concatenate([r, s]), 99.5))
        ax.plot([0, hi], [0, hi], "k--", lw=1, label="equal")
        ax.axvline(np.median(r), color="C2", lw=1, label="render median")
        ax.axhline(np.median(s), color="C3", lw=1, label="surrogate median")
        ax.set_xlim(0, hi)
        ax.set_ylim(0, hi)
        sym = "εt" if k == "et" else "εr"
        ax.set_xlabel(f"rendered pipeline {sym} ({unit})")
        ax.set_ylabel(f"jitted surrogate {sym} ({unit})")
        ax.set_title(
            f"{sym}: Spearman ρ {cmp[f'{k}_spearman']:.2f} (mean of draws "
            f"{cmp[f'{k}_spearman_expected']:.2f})",
            fontsize=10,
        )
        ax.legend(fontsize=7)
    fig.suptitle(f"End-effector error per pose, {int(b.sum())} poses: rendered ArUco vs surrogate")
    fig.tight_layout()
    save_figure(fig, path)
