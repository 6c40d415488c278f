"""How rough is a keypoint detector's error as a function of the pose? (issue 14)

A surrogate learned from the pose can teach an agent only what varies smoothly with the
pose. This script measures, for the learned keypoint network (``keypoint_cnn``), the error
of each of its 9 keypoints against the true projection on the same rendered frames that
``distill.py`` validates on (its held-out poses and its 12 one-step moves from each episode
start, two noise draws each, same seeds), and prints:

* per keypoint: the rms pixel error and its draw-to-draw correlation (the systematic share:
  how much of the error is a fixed function of the pose rather than image noise);
* under one move of the keypoint family (2 mm / 1 deg): how far the true keypoints move
  in the image, how much each keypoint's *error* changes, and the draw-to-draw
  correlation of that change (the systematic share of the per-move signal an agent would
  learn from).

An error that changes by about as much as the keypoint moves is a field with structure at
the step scale, which no smooth function of the pose fitted to ~30k poses resolves::

    python examples/keypoint_error_roughness.py               # 901 s on a 2-core CPU
    python examples/keypoint_error_roughness.py --heldout 60 --move-starts 8   # 89 s

``--estimator keypoint_cnn_tta`` measures the same for the network averaged over 16 window
shifts (test-time shift averaging, ``keypoints.predict``): with ``--heldout 60
--move-starts 8`` (85 s) its errors change by 0.17-0.60 px rms under one move, against
0.30-1.51 px for the network alone; on the full sets (783 s) 0.18-0.63 px against 0.34-1.38
(docs/distill.md).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np


def _corr(a, b) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def keypoint_errors(sample_set, estimator, renderer, scene, batch: int = 16):
    """(uv error (M, 9, 2) px, NaN where the estimate is invalid; true uv (M, 9, 2))."""
    from squeeze_jax.distill.collect import true_T_C_E
    from squeeze_jax.robot.camera import project

    q, seeds = sample_set.q, sample_set.seeds
    uv_true = np.asarray(project(scene.K, true_T_C_E(q), scene.keypoints_E)[0], np.float64)
    err = np.full(uv_true.shape, np.nan)
    for i0 in range(0, len(q), batch):
        idx = range(i0, min(len(q), i0 + batch))
        rgb = np.stack([renderer.render(q[i], int(seeds[i]), depth=False).rgb for i in idx])
        for i, det in zip(idx, estimator.detect_batch(rgb, scene)):
            if det.valid:
                err[i] = det.uv - uv_true[i]
    return err, uv_true


def _by_draw(x, pose_index, draw, n_pose):
    out = np.full((2, n_pose) + x.shape[1:], np.nan)
    out[draw, pose_index] = x
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0, help="distill.py's --seed (0)")
    ap.add_argument("--heldout", type=int, default=1000, help="held-out poses (1000)")
    ap.add_argument("--move-starts", type=int, default=150, help="episode starts (150)")
    ap.add_argument(
        "--estimator",
        default="keypoint_cnn",
        choices=("keypoint_cnn", "keypoint_cnn_tta"),
        help="the network alone, or averaged over 16 window shifts (keypoint_cnn)",
    )
    ap.add_argument(
        "--gross-px", type=float, default=8.0, help="keypoint errors above this are left out (8)"
    )
    args = ap.parse_args(argv)

    from squeeze_jax.distill import plan
    from squeeze_jax.estimators.families import FAMILIES
    from squeeze_jax.perception.image_estimators import image_estimator
    from squeeze_jax.perception.render import Renderer
    from squeeze_jax.robot.scene import load_scene

    scene = load_scene()
    est = image_estimator(args.estimator)
    step = tuple(float(x) for x in FAMILIES["keypoint"][1:])
    renderer = Renderer(scene, marker=False)
    t0 = time.time()

    h = plan.heldout_set(args.seed, args.heldout)
    e, _ = keypoint_errors(h, est, renderer, scene)
    E = _by_draw(e, h.pose_index, h.draw, int(h.pose_index.max()) + 1)  # (2, P, 9, 2)
    ok = np.all(np.isfinite(E) & (np.abs(E) < args.gross_px), (0, 3))  # (P, 9)
    print(f"held-out poses: {E.shape[1]}, two draws each ({time.time() - t0:.0f} s)")
    print("| keypoint | rms error px | systematic share u | v |")
    print("|---|---|---|---|")
    for j in range(9):
        m = ok[:, j]
        rms = math.sqrt(np.mean(E[0, m, j] ** 2))
        su, sv = (_corr(E[0, m, j, c], E[1, m, j, c]) for c in (0, 1))
        print(f"| {j} | {rms:.2f} | {su:.3f} | {sv:.3f} |")

    m_set = plan.move_set(args.seed, args.move_starts, [step])
    S, Cn = m_set.extra["feasible"].shape
    cols = m_set.extra["moves"][step]
    em, uvm = keypoint_errors(m_set, est, renderer, scene)
    EM = _by_draw(em, m_set.pose_index, m_set.draw, S * Cn).reshape(2, S, Cn, 9, 2)
    UM = np.zeros((S * Cn, 9, 2))
    UM[m_set.pose_index] = uvm
    UM = UM.reshape(S, Cn, 9, 2)
    feas = m_set.extra["feasible"][:, cols] & m_set.extra["feasible"][:, :1]
    dE = EM[:, :, cols] - EM[:, :, :1]  # (2, S, 12, 9, 2)
    dU = np.linalg.norm(UM[:, cols] - UM[:, :1], axis=-1)  # (S, 12, 9)
    small = np.abs(EM[:, :, cols]) < args.gross_px
    g = feas[..., None, None] & np.all(np.isfinite(dE) & small, 0)
    print(
        f"\none move ({step[0] * 1000:.0f} mm / {math.degrees(step[1]):.0f} deg) from "
        f"{S} starts, two draws each ({time.time() - t0:.0f} s in all)"
    )
    print("| keypoint | median image shift px | rms change of error px | its systematic share |")
    print("|---|---|---|---|")
    for j in range(9):
        m = g[..., j, 0] & g[..., j, 1]
        shift = float(np.median(dU[..., j][feas]))
        d0, d1 = dE[0][..., j, :][m], dE[1][..., j, :][m]
        rms = math.sqrt(np.mean(d0**2))
        print(f"| {j} | {shift:.2f} | {rms:.2f} | {_corr(d0.ravel(), d1.ravel()):.3f} |")


if __name__ == "__main__":
    main()
