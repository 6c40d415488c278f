"""Distilled surrogates against their real image estimators: validation and speed.

    python benchmarks/distill.py validate models/distilled/marker models/distilled/keypoint_cnn
    python benchmarks/distill.py speed models/distilled/marker
    python benchmarks/distill.py all models/distilled/*/

``validate`` recomputes each folder's validation from the rendered held-out samples that
``distill.py`` wrote (``samples/heldout_*``, ``samples/moves_*``; the rendering is not
redone) and prints the table of ``validation.md``: per-pose and per-move Spearman ρ with
the real estimator's draw-to-draw ceiling, quantiles, KS, repeatability. ``speed`` times
one estimate of the jitted surrogate (a batch of 1024 configurations) against rendering a
frame and running the real estimator on it, and prints the ratio.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import squeeze_jax as sj
from squeeze_jax import estimators
from squeeze_jax.distill import collect, model, plan, validate


def _data(folder: Path, sur) -> dict:
    cfg = sur.config
    d = {}
    for split in ("heldout", "moves"):
        d[split] = collect.load_samples(folder, split)
    # The move plan (configurations and which column is which move) is recomputed from
    # the seed; the samples' configurations must match it.
    group = [tuple(s) for s in cfg["move_steps"]]
    mp = plan.move_set(cfg["seed"], cfg["move_starts"], group)
    if not np.allclose(mp.q, d["moves"]["q"]):
        raise SystemExit(f"{folder}: the move samples do not match the plan of its config")
    hp = plan.heldout_set(cfg["seed"], cfg["heldout"])
    for split, p in (("heldout", hp), ("moves", mp)):
        d[split].update(pose_index=p.pose_index, draw=p.draw)
    d["moves_plan"] = mp
    return d


def cmd_validate(folders):
    for f in folders:
        sur = model.load(f)
        if not list((Path(f) / "samples").glob("heldout_*.npz")):
            print(
                f"{f}: no rendered samples (they are not committed); run its TRAIN_COMMAND, "
                "which resumes from any shards present, then validate again"
            )
            continue
        val = validate.validate(
            sur, _data(Path(f), sur), (sur.config["step_t"], sur.config["step_r"])
        )
        print(validate.to_markdown(sur.config.get("name", Path(f).name), val))


def cmd_speed(folders, n_frames: int = 20):
    scene = sj.load_scene()
    q = np.asarray(sj.sample_initial(scene, jax.random.PRNGKey(7_000_001), 1024).q)
    from squeeze_jax.perception.image_estimators import RenderedEstimator

    print(
        "| estimator | surrogate µs / estimate (batch 1024) | rendered + real ms / estimate "
        "| ratio |"
    )
    print("|---|---|---|---|")
    for f in folders:
        sur = model.load(f)
        est = estimators.make("distilled", path=str(f))
        fn = jax.jit(lambda k, qq: est(k, scene, qq))
        jax.block_until_ready(fn(jax.random.PRNGKey(0), q))
        t = time.perf_counter()
        for i in range(20):
            jax.block_until_ready(fn(jax.random.PRNGKey(i), q))
        t_sur = (time.perf_counter() - t) / (20 * len(q))
        real = RenderedEstimator(scene, collect.resolve(sur.config["spec"]), strict=True)
        real.estimate_one(jax.random.PRNGKey(0), q[0])  # build the renderer, warm up
        t = time.perf_counter()
        for i in range(n_frames):
            real.estimate_one(jax.random.PRNGKey(i), q[i])
        t_real = (time.perf_counter() - t) / n_frames
        real.close()
        print(
            f"| {sur.config.get('name')} | {t_sur * 1e6:.1f} | {t_real * 1e3:.1f} | "
            f"{t_real / t_sur:.0f}x |"
        )


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("what", choices=["validate", "speed", "all"])
    ap.add_argument("folders", nargs="+", type=Path)
    args = ap.parse_args(argv)
    if args.what in ("validate", "all"):
        cmd_validate(args.folders)
    if args.what in ("speed", "all"):
        cmd_speed(args.folders)


if __name__ == "__main__":
    main()
