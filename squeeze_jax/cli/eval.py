"""Evaluate a trained agent with the paper's protocol (IV-C): Tables I-IV, Fig. 5, baselines.

    python eval.py --model models/depth                 # 100 held-out episodes -> models/depth/eval
    python eval.py --model models/marker --episodes 200 --out /tmp/marker-eval
    python eval.py --model models/depth --ablation step_index    # paper Fig. 8 (trains 2 runs)
    python eval.py --model models/depth --ablation action_scale  # paper Fig. 9 (trains 6 runs)

Initial poses come from ``PRNGKey(evaluation.EVAL_SEED_OFFSET + seed)``, disjoint from the
training keys and the estimator-tuning key. Every method starts from the same poses:

  initial       the initial pose alone
  agent         the trained policy, argmax actions (and ``agent_sampled``: sampled actions)
  random        uniform over the 13 actions, stop included (the same stop rule)
  oracle        greedy on the ground truth: moves to the neighbour of lowest true ADD (an
                upper bound no real system has)
  oracle_hand_eye  the same, greedy on the true hand-eye εt of the single-pose calibration
  model_based   no training: moves to the neighbour whose predicted PnP covariance is smallest

Writes to --out (default <model>/eval): report.md and report.json (Tables I-III, and Table
IV for the marker family), add_threshold.png, error_distributions.png, trajectory.png.
Reports are written atomically. A thin CLI over squeeze_jax.evaluation (run, ablation).

    python eval.py --model models/marker --render            # estimates from rendered images
    python eval.py --model models/marker --render --video 5  # + 5 episode videos

    python eval.py --model models/keypoint --render --image-estimator keypoint_cnn
    python eval.py --model models/depth --render --image-estimator keypoint_cnn_rgbd
    python eval.py --model models/distilled/marker/agent --render   # the distilled estimator's
    python eval.py --model runs/mine/agent --render --image-estimator mypkg.pose:estimate
    python eval.py --model runs/inloop --image-estimator mypkg.pose:estimate  # trained with it

A run trained with ``train.py --cell`` is evaluated in its own cell (its ``cell.yaml``):
``--render`` draws that cell's camera at its resolution and reads the frames with that
cell's intrinsics and marker side. ``--cell FILE`` is a check, not an override: a cell
other than the run's (``robot.view.view_sha256``: another camera, resolution, arm or
marker) is refused, as is a cell for a run trained without one (the shipped Gen3 Lite
scene) unless it compiles to that scene (``cells/gen3_lite.yaml``).

    python eval.py --model runs/mycell_agent --render --cell cells/mycell.yaml

``--render`` replaces the jitted surrogate by an image estimator of
``squeeze_jax.perception`` on frames from MuJoCo's offscreen renderer:

  marker             cv2.aruco + cv2.solvePnP (IPPE_SQUARE); the default for marker models
  keypoint_cnn       the learned keypoint network + PnP (DOPE analogue); keypoint models
  keypoint_cnn_tta   keypoint_cnn averaged over 16 one-pixel shifts of its fine window
  keypoint_cnn_rgbd  keypoint_cnn refined by ICP on the depth image (DenseFusion analogue);
                     depth models
  module:function    your own estimate(frame, scene) -> (T_C_E_hat, valid)

A model trained on a distilled surrogate defaults to the estimator it was distilled from.
A name in a model's files (its config.json, its surrogate's) is looked up among the
registered estimators and never imported: a downloaded model folder runs no code of its
own. Your module:function is imported only when you name it with --image-estimator.
It evaluates the initial pose, the agent, random actions, the model-based baseline and the
hand-eye oracle (``--methods`` picks; the oracles render all 12 neighbours at every step)
on the same held-out episodes (Table I rows), and for marker models Table IV's
calibrations. It writes
<out>/rendered/ (marker) or <out>/rendered_<NAME>/ (the others), with ``_validation``
appended under ``--validation``: report.md and report.json; ``--video N`` adds
videos/episode_XXX.mp4 for the first N episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path

from squeeze_jax.estimators.families import FAMILIES
from squeeze_jax.evaluation.ablation import ABLATIONS, run_ablation
from squeeze_jax.evaluation.markdown import summary_lines
from squeeze_jax.evaluation.paper import METHODS
from squeeze_jax.evaluation.run import (
    RENDERED_METHODS,
    SURROGATE_METHODS,
    EvalError,
    EvalOptions,
    evaluation_env_config,
    run_rendered,
    run_surrogate,
)
from squeeze_jax.perception.image_estimators import (
    IMAGE_ESTIMATORS,
    CollectError,
    import_image_estimator,
)
from squeeze_jax.rl.env import make_env
from squeeze_jax.rl.policy import load_policy

__all__ = ["main", "evaluation_env_config"]


def _parser():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--model", type=Path, required=True, help="run directory, e.g. models/depth")
    ap.add_argument("--episodes", type=int, default=100, help="held-out episodes (default 100)")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    ap.add_argument("--out", type=Path, help="report directory (default: <model>/eval)")
    ap.add_argument(
        "--validation",
        action="store_true",
        help="use the validation keys (for choosing training settings), not the held-out ones",
    )
    ap.add_argument(
        "--estimator",
        choices=sorted(FAMILIES),
        help="estimator family; must be the model's (a check, not an override)",
    )
    ap.add_argument("--estimator-seed", type=int, help="estimator instance (default: the model's)")
    ap.add_argument(
        "--estimator-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a physics parameter of the estimator (repeatable)",
    )
    ap.add_argument(
        "--methods",
        default=None,
        help="comma-separated methods besides the initial pose (default: agent,"
        "agent_sampled,random,oracle,oracle_hand_eye,model_based; with --render: "
        "agent,random,model_based,oracle_hand_eye, the oracles rendering all 12 "
        "neighbours at every step)",
    )
    ap.add_argument("--multi-pose", type=int, default=10, help="poses per calibration in Table III")
    ap.add_argument(
        "--viewpoints", type=int, default=20, help="marker viewpoints per calibration (Table IV)"
    )
    ap.add_argument(
        "--table4-calibrations",
        type=int,
        default=20,
        help="calibrations in Table IV (marker family; episodes = viewpoints x this)",
    )
    ap.add_argument(
        "--render",
        action="store_true",
        help="estimate from rendered images with an image estimator instead of the "
        "surrogate; writes <out>/rendered/ or <out>/rendered_<NAME>/ (+ _validation)",
    )
    ap.add_argument(
        "--image-estimator",
        default=None,
        metavar="NAME|module:function",
        help="with --render: " + ", ".join(IMAGE_ESTIMATORS) + ", or module:function with "
        "estimate(frame, scene) -> (T_C_E_hat, valid) (default: marker for marker "
        "models, keypoint_cnn for keypoint models, keypoint_cnn_rgbd for depth models, "
        "the distilled estimator for distilled models)",
    )
    ap.add_argument(
        "--keypoint-weights",
        type=Path,
        default=None,
        help="with --image-estimator keypoint_cnn[_tta|_rgbd]: the network file (default: the "
        "shipped models/keypoint_cnn/keypoint_net.msgpack)",
    )
    ap.add_argument(
        "--video",
        type=int,
        nargs="?",
        const=5,
        default=0,
        metavar="N",
        help="with --render: write MP4 videos of the first N episodes (default 5)",
    )
    ap.add_argument(
        "--cell",
        default=None,
        metavar="FILE",
        help="the cell the run trained in (a check: the run is always evaluated in its own "
        "cell, its cell.yaml; another cell is refused)",
    )
    ap.add_argument("--ablation", choices=sorted(ABLATIONS), help="train and compare variants")
    ap.add_argument("--ablation-steps", type=int, default=20_000, help="env steps per ablation run")
    return ap


def _parse_params(ap, items):
    out = {}
    for it in items:
        if "=" not in it:
            ap.error(f"--estimator-param: expected KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = float(v)
        except ValueError:
            ap.error(f"--estimator-param: {k} needs a number, got {v!r}")
    return out


def _cell_mismatch(cell_arg, env, model) -> str:
    """Why ``cell_arg`` is not the cell the run in ``model`` trained in (``env``'s scene),
    or "" when it is (the same ``view_sha256``)."""
    from squeeze_jax.robot.cell import load_cell
    from squeeze_jax.robot.view import view_sha256

    try:
        cell = load_cell(cell_arg, check=False)
    except ValueError as e:
        return str(e)
    if view_sha256(cell.scene) == view_sha256(env.scene):
        return ""
    run = env.config.cell
    trained = f"its cell {run}" if run else "the shipped Gen3 Lite scene (no --cell)"
    w, h = env.scene.image_size
    cw, ch = cell.scene.image_size
    return (
        f"{model} trained in {trained} ({w}x{h}, marker {float(env.scene.marker_side):g} m), "
        f"not in cell {cell.name!r} ({cw}x{ch}, marker {float(cell.scene.marker_side):g} m; "
        "another camera, resolution, arm or marker). A run is evaluated in its own cell: drop "
        "--cell, or train in this one with `python train.py --cell "
        f"{cell_arg} ...`"
    )


def main(argv=None) -> int:
    """``eval.py``'s command line: returns the exit status (0, or 2 for an error it names)."""
    ap = _parser()
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    if args.multi_pose < 1 or args.viewpoints < 3 or args.table4_calibrations < 0:
        ap.error("--multi-pose >= 1, --viewpoints >= 3 and --table4-calibrations >= 0")
    params = _parse_params(ap, args.estimator_param)
    if args.methods is None:
        args.methods = ",".join(RENDERED_METHODS if args.render else SURROGATE_METHODS)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS or m == "initial"]
    if bad:
        ap.error(f"--methods: unknown {bad}; choose from {list(METHODS[1:])}")

    try:
        policy = load_policy(args.model)
    except (FileNotFoundError, ValueError) as e:
        print(f"eval.py: error: {e}", file=sys.stderr)
        return 2
    env_cfg = policy.config.env
    env_cfg, scaled = evaluation_env_config(env_cfg)
    if scaled:
        print(
            f"{args.model}: trained on the surrogate with {scaled}; evaluated on it as "
            "fitted (give --estimator-param to override)",
            flush=True,
        )
    if args.estimator is not None and args.estimator != env_cfg.estimator:
        print(
            f"eval.py: error: {args.model} was trained with the {env_cfg.estimator!r} "
            f"estimator; it cannot be evaluated with {args.estimator!r} (its observations "
            "and step sizes belong to another family). Train one with "
            f"`python train.py --estimator {args.estimator}`.",
            file=sys.stderr,
        )
        return 2
    spec = dict(env_cfg.estimator_params).get("image_estimator")
    in_loop = env_cfg.estimator == "rendered" and args.image_estimator == spec
    stray = args.keypoint_weights or (args.image_estimator and not in_loop)
    if stray and not (args.render or args.ablation):
        ap.error(
            "--image-estimator and --keypoint-weights need --render (without it, "
            "--image-estimator may only name the estimator a rendered-in-the-loop model "
            "was trained with)"
        )
    if args.image_estimator and ":" in args.image_estimator:
        # The user's own module:function, named on this command line: imported and
        # registered here (a name in the model's files is never imported).
        try:
            import_image_estimator(args.image_estimator)
        except CollectError as e:
            print(f"eval.py: error: --image-estimator: {e}", file=sys.stderr)
            return 2
    if args.estimator_seed is not None or params:
        merged = dict(env_cfg.estimator_params)
        merged.update(params)
        seed = env_cfg.estimator_seed if args.estimator_seed is None else args.estimator_seed
        env_cfg = dataclasses.replace(
            env_cfg, estimator_seed=seed, estimator_params=tuple(sorted(merged.items()))
        )
    try:
        env = make_env(env_cfg)
    except (ValueError, TypeError) as e:
        where = ""
        if env_cfg.estimator == "rendered" and str(e).startswith("image_estimator:"):
            where = f"{args.model / 'config.json'}: env.estimator_params."
        print(f"eval.py: error: {where}{e}", file=sys.stderr)
        return 2
    if args.cell is not None:
        bad = _cell_mismatch(args.cell, env, args.model)
        if bad:
            print(f"eval.py: error: --cell {args.cell}: {bad}", file=sys.stderr)
            return 2
    out = args.out or (args.model / "eval")
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / ".write-test").write_text("")
        (out / ".write-test").unlink()
    except OSError as e:
        print(f"eval.py: error: cannot write to {out}: {e}", file=sys.stderr)
        return 2

    if args.ablation:
        lines = run_ablation(
            args.ablation,
            policy,
            out,
            steps=args.ablation_steps,
            seed=args.seed,
            episodes=args.episodes,
        )
        print("\n".join(lines))
        return 0
    if args.video and not args.render:
        ap.error("--video needs --render")
    opts = EvalOptions(
        model=args.model,
        episodes=args.episodes,
        seed=args.seed,
        validation=args.validation,
        methods=tuple(methods),
        multi_pose=args.multi_pose,
        viewpoints=args.viewpoints,
        table4_calibrations=args.table4_calibrations,
        image_estimator=args.image_estimator,
        keypoint_weights=args.keypoint_weights,
        video=args.video,
        command="python eval.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:])),
    )
    if args.render:
        try:
            rep, rdir = run_rendered(opts, policy, env, out)
        except EvalError as e:
            print(f"eval.py: error: {e}", file=sys.stderr)
            return 2
        print(summary_lines(rep))
        print(f"wrote {rdir}/report.md and report.json in {rep['meta']['seconds']:.0f} s")
        return 0
    rep = run_surrogate(opts, policy, env, out)
    print(summary_lines(rep))
    print(f"wrote {out}/report.md, report.json and 3 figures in {rep['meta']['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
