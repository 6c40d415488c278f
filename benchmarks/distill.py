"""Distilled surrogates against their real image estimators: validation and speed.

    python benchmarks/distill.py validate models/distilled/marker models/distilled/keypoint_cnn
    python benchmarks/distill.py speed models/distilled/marker
    python benchmarks/distill.py all models/distilled/*/
    python benchmarks/distill.py along models/distilled/keypoint_cnn_along \
        models/distilled/keypoint_cnn

``validate`` recomputes each folder's validation from the rendered held-out samples that
``distill.py`` wrote (``samples/heldout_*``, ``samples/moves_*``; the rendering is not
redone) and prints the table of ``validation.md``: per-pose and per-move Spearman ρ with
the real estimator's draw-to-draw ceiling, quantiles, KS, repeatability. ``speed`` times
one estimate of the jitted surrogate (a batch of 1024 configurations) against rendering a
frame and running the real estimator on it, and prints the ratio (a folder distilled from
your own ``module:function`` needs ``--image-estimator module:function``: the name in its
config.json is never imported). ``along`` takes a folder
that ``distill.py --along`` wrote and, on its rendered samples along the agent's own
trajectories (``samples/along*``), prints each listed surrogate's per-move ρ: the Spearman
ρ between the surrogate's (median of 32 draws) and the real estimator's (one draw) change
in hand-eye εt under each feasible move from each visited state. For a surrogate that was
not fitted to those samples it is a held-out number; for the one that was, a fit check.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import squeeze_jax as sj
from squeeze_jax import estimators
from squeeze_jax.core.stats import spearman
from squeeze_jax.distill import collect, model, plan, validate
from squeeze_jax.perception.image_estimators import (
    CollectError,
    RenderedEstimator,
    import_image_estimator,
    resolve,
)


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
    real_fns = {}
    for f in folders:  # the real estimators, through the registry only (never imported)
        spec = model.load(f).config["spec"]
        try:
            real_fns[f] = resolve(spec)
        except CollectError as e:
            raise SystemExit(f"{Path(f) / 'config.json'}: spec: {e}") from None
    scene = sj.load_scene()
    q = np.asarray(sj.sample_initial(scene, jax.random.PRNGKey(7_000_001), 1024).q)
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
        real = RenderedEstimator(scene, real_fns[f], strict=True)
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


def cmd_along(folders, n_draws: int = 32):
    from squeeze_jax.distill.along import along_set

    src = Path(folders[0])
    cfg = model.load(src).config
    a = cfg.get("along")
    if a is None:
        raise SystemExit(f"{src}: not made with distill.py --along (its config has no 'along')")
    s = along_set(
        a["policy"], seed=cfg["seed"], round_=a["round"], episodes=a["episodes"],
        max_states=a["states"],
    )  # fmt: skip
    d = collect.load_samples(src, f"along{a['round']}")
    if not np.allclose(s.q, d["q"]):
        raise SystemExit(f"{src}: the along samples do not match the plan of its config")
    T_C_R = np.asarray(sj.load_scene().T_C_R, np.float64)
    feas = s.extra["feasible"]
    n_state = feas.shape[0]
    slot = np.full(feas.shape, -1)
    slot[feas] = np.arange(int(feas.sum()))  # sample row of (state, config), -1 if infeasible

    def delta(x):  # per-sample values -> (states, 12) change under each move, NaN if none
        v = np.where(slot >= 0, x[np.maximum(slot, 0)], np.nan)
        return v[:, 1:] - v[:, :1]

    _, _, he = validate.errors(d["T_C_E"], d["T_hat"], T_C_R)
    dr = delta(np.where(np.asarray(d["valid"], bool), he, np.nan))
    print(f"{src}: {n_state} visited states of {a['policy']}, {int(feas[:, 1:].sum())} moves")
    print("| surrogate | fitted to these samples | per move ρ Δ hand-eye εt | best move agreed |")
    print("|---|---|---|---|")
    for f in folders:
        sur = model.load(f)
        Ts, vs = validate.surrogate_draws(
            sur, jax.random.PRNGKey(9_200_000), d["T_C_E"], d["q"], n_draws
        )
        _, _, she = validate.errors(np.asarray(d["T_C_E"])[None], Ts, T_C_R)
        ds = delta(validate.median_valid(she, vs))
        ok = np.isfinite(dr) & np.isfinite(ds)
        rho = spearman(dr[ok], ds[ok])
        full = np.isfinite(dr).all(1) & np.isfinite(ds).all(1)
        agree = float(np.mean(np.argmin(dr[full], 1) == np.argmin(ds[full], 1)))
        fitted = (sur.config.get("along") or {}).get("policy") == a["policy"]
        print(f"| {f} | {'yes' if fitted else 'no'} | {rho:.3f} (n {int(ok.sum())}) | "
              f"{100 * agree:.1f} % of {int(full.sum())} |")  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("what", choices=["validate", "speed", "along", "all"])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument(
        "--image-estimator",
        action="append",
        default=[],
        metavar="module:function",
        help="speed: import your own estimator that a folder was distilled from (repeatable)",
    )
    args = ap.parse_args(argv)
    for spec in args.image_estimator:
        try:
            import_image_estimator(spec)
        except CollectError as e:
            ap.error(f"--image-estimator: {e}")
    if args.what in ("validate", "all"):
        cmd_validate(args.folders)
    if args.what in ("speed", "all"):
        cmd_speed(args.folders)
    if args.what == "along":
        cmd_along(args.folders)


if __name__ == "__main__":
    main()
