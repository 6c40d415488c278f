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
Reports are written atomically. A thin CLI over squeeze_jax.evaluation.report.

    python eval.py --model models/marker --render            # estimates from rendered images
    python eval.py --model models/marker --render --video 5  # + 5 episode videos

    python eval.py --model models/keypoint --render --image-estimator keypoint_cnn
    python eval.py --model models/depth --render --image-estimator keypoint_cnn_rgbd
    python eval.py --model models/distilled/marker/agent --render   # the distilled estimator's
    python eval.py --model runs/mine/agent --render --image-estimator mypkg.pose:estimate
    python eval.py --model runs/inloop --image-estimator mypkg.pose:estimate  # trained with it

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
import json
import shlex
import sys
import time
from pathlib import Path

DEFAULT_IMAGE_ESTIMATOR = {
    "marker": "marker",
    "keypoint": "keypoint_cnn",
    "depth": "keypoint_cnn_rgbd",
}
ABLATIONS = {
    # Fig. 8: with and without the step index in the state.
    "step_index": [("with n", {}), ("without n", {"include_step": False})],
    # Fig. 9: rotation 1/2/4° at 0.2 cm; translation 0.1/0.2/0.5/1.0 cm at 2°.
    "action_scale": [
        (f"δr {r}°, δt 0.2 cm", {"step_t": 0.002, "step_r_deg": r}) for r in (1.0, 2.0, 4.0)
    ]
    + [(f"δt {t} cm, δr 2°", {"step_t": t / 100, "step_r_deg": 2.0}) for t in (0.1, 0.5, 1.0)],
}


def _parser():
    from squeeze_jax.estimators.families import FAMILIES
    from squeeze_jax.perception import IMAGE_ESTIMATORS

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
    ap.add_argument("--ablation", choices=sorted(ABLATIONS), help="train and compare variants")
    ap.add_argument("--ablation-steps", type=int, default=20_000, help="env steps per ablation run")
    return ap


def evaluation_env_config(cfg):
    """The environment an agent is evaluated in: its training one, except that an agent
    trained on a distilled surrogate's systematic field alone (``noise`` / ``failures``
    scaled) is evaluated on the surrogate as fitted, so that its episodes (whose resets
    redraw invalid estimates) and estimates are every agent's on that surrogate. Returns
    (config, the scales dropped)."""
    import dataclasses

    if cfg.estimator != "distilled":
        return cfg, {}
    p = dict(cfg.estimator_params)
    scaled = {k: p.pop(k) for k in ("noise", "failures") if k in p}
    if not scaled:
        return cfg, {}
    return dataclasses.replace(cfg, estimator_params=tuple(sorted(p.items()))), scaled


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


def main(argv=None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")
    if args.multi_pose < 1 or args.viewpoints < 3 or args.table4_calibrations < 0:
        ap.error("--multi-pose >= 1, --viewpoints >= 3 and --table4-calibrations >= 0")
    params = _parse_params(ap, args.estimator_param)
    from squeeze_jax.evaluation import report as R

    if args.methods is None:
        args.methods = (
            "agent,random,model_based,oracle_hand_eye"
            if args.render
            else "agent,agent_sampled,random,oracle,oracle_hand_eye,model_based"
        )
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in R.METHODS or m == "initial"]
    if bad:
        ap.error(f"--methods: unknown {bad}; choose from {list(R.METHODS[1:])}")

    import dataclasses

    import jax

    import squeeze_jax as sj
    from squeeze_jax.evaluation import rollouts as E
    from squeeze_jax.rl.training import atomic_write_text

    try:
        policy = sj.load_policy(args.model)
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
        from squeeze_jax.distill.collect import CollectError, import_image_estimator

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
        env = sj.make_env(env_cfg)
    except (ValueError, TypeError) as e:
        where = ""
        if env_cfg.estimator == "rendered" and str(e).startswith("image_estimator:"):
            where = f"{args.model / 'config.json'}: env.estimator_params."
        print(f"eval.py: error: {where}{e}", file=sys.stderr)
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
        return _ablation(args, policy, out)
    if args.video and not args.render:
        ap.error("--video needs --render")
    if args.render:
        return _rendered(args, argv, policy, env, out)

    t0 = time.time()
    offset = E.VALIDATION_SEED_OFFSET if args.validation else E.EVAL_SEED_OFFSET
    eval_key = offset + args.seed
    key = jax.random.PRNGKey(eval_key)
    builders = {
        "agent": (lambda o, k: policy.act(o, k, True), False),
        "agent_sampled": (lambda o, k: policy.act(o, k, False), False),
        "random": (E.random_policy(env), False),
        "oracle": (E.make_oracle(env), True),
        "oracle_hand_eye": (E.make_oracle(env, "hand_eye"), True),
        "model_based": (E.make_model_based(env), True),
    }
    print(
        f"{args.model}: estimator {env_cfg.estimator} (seed {env_cfg.estimator_seed}), "
        f"{args.episodes} {'validation' if args.validation else 'held-out'} episodes, "
        f"key {eval_key}",
        flush=True,
    )
    t = time.time()
    rollouts = R.evaluate(env, {m: builders[m] for m in methods}, key, args.episodes)
    print(f"  {', '.join(methods)}: {time.time() - t:.1f} s (one compiled rollout)", flush=True)
    meta = _meta(
        args,
        argv,
        eval_key,
        env_cfg.estimator,
        env_cfg.estimator_seed,
        dict(env_cfg.estimator_params),
    )
    rep = R.build_report(env, rollouts, meta, multi_pose_k=args.multi_pose)
    family = sj.estimators.family_of(env_cfg.estimator, env_cfg.estimator_params)
    if family == "marker" and "agent" in methods and args.table4_calibrations:
        t = time.time()
        n4 = args.viewpoints * args.table4_calibrations
        k4 = jax.random.PRNGKey(eval_key + 500_000)  # its own held-out poses
        r4 = R.evaluate(env, {"agent": builders["agent"]}, k4, n4)
        rep["table4"] = R.table_iv(env, r4, args.viewpoints)
        rep["table4"]["eval_key"] = eval_key + 500_000
        print(f"  table IV       {time.time() - t:6.1f} s ({n4} episodes)", flush=True)
    R.plot_add_curves(env, rollouts, out / "add_threshold.png")
    R.plot_distributions(env, rollouts, out / "error_distributions.png")
    if "agent" in methods:
        steps = R.episode_states(env, builders["agent"][0], key, episode=0)
        R.plot_trajectory(env, steps, out / "trajectory.png")
    meta["seconds"] = time.time() - t0
    atomic_write_text(out / "report.json", json.dumps(rep, indent=2))
    md = R.to_markdown(rep)
    atomic_write_text(out / "report.md", md + "\n")
    print(_summary_lines(rep))
    print(f"wrote {out}/report.md, report.json and 3 figures in {meta['seconds']:.0f} s")
    return 0


_PIPELINES = {
    "marker": "MuJoCo offscreen renderer + cv2.aruco + cv2.solvePnP (IPPE_SQUARE)",
    "keypoint_cnn": "MuJoCo offscreen renderer + the keypoint network + PnP",
    "keypoint_cnn_tta": "MuJoCo offscreen renderer + the keypoint network averaged over 16 "
    "window shifts + PnP",
    "keypoint_cnn_rgbd": "MuJoCo offscreen renderer (RGB-D) + the keypoint network + PnP + "
    "ICP on the depth (small_gicp)",
}
_PIPELINE_TEXT = {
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


def _rendered(args, argv, policy, env, out) -> int:
    """--render: initial pose, agent and random actions with estimates from rendered images."""
    import jax

    from squeeze_jax.distill.collect import CollectError, resolve
    from squeeze_jax.estimators.families import family_of
    from squeeze_jax.evaluation import rendered as rollout
    from squeeze_jax.evaluation import report as R
    from squeeze_jax.evaluation import rollouts as E
    from squeeze_jax.perception import aruco, image_estimators, render
    from squeeze_jax.rl.training import atomic_write_text

    family = family_of(env.config.estimator, env.config.estimator_params)
    default = DEFAULT_IMAGE_ESTIMATOR.get(family)
    origin = "--image-estimator"
    if env.config.estimator == "distilled":  # the estimator it was distilled from
        from squeeze_jax.distill.model import load

        sur = load(dict(env.config.estimator_params)["path"])
        default, origin = sur.config.get("spec"), f"{Path(sur.folder) / 'config.json'}: spec"
    if env.config.estimator == "rendered":  # the estimator it was trained with
        default = dict(env.config.estimator_params)["image_estimator"]
        origin = f"{args.model / 'config.json'}: env.estimator_params.image_estimator"
    name = args.image_estimator or default
    if args.image_estimator:
        origin = "--image-estimator"
    if name is not None and name not in image_estimators.IMAGE_ESTIMATORS:
        try:  # through the registry only: a name from a file never imports code
            resolve(name)
        except CollectError as e:
            msg = str(e).removeprefix("image estimator: ")
            print(f"eval.py: error: {origin}: {msg}", file=sys.stderr)
            return 2
    if name is None:
        print(
            f"eval.py: error: {args.model} uses {family!r}; choose an image estimator with "
            f"--image-estimator ({', '.join(image_estimators.IMAGE_ESTIMATORS)})",
            file=sys.stderr,
        )
        return 2
    try:
        render.gl_backend()
    except render.RenderError as e:
        print(f"eval.py: error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    offset = E.VALIDATION_SEED_OFFSET if args.validation else E.EVAL_SEED_OFFSET
    eval_key = offset + args.seed
    if name == "marker":
        est = aruco.RenderedMarker(env.scene, strict=True)
        rdir = out / "rendered"
    else:
        kw = {} if args.keypoint_weights is None else {"weights": args.keypoint_weights}
        try:
            if name in image_estimators.IMAGE_ESTIMATORS:
                img_est = image_estimators.image_estimator(name, **kw)
            else:
                img_est = resolve(name)
        except (FileNotFoundError, ValueError) as e:
            print(f"eval.py: error: {e}", file=sys.stderr)
            return 2
        est = image_estimators.RenderedEstimator(env.scene, img_est, strict=True)
        rdir = out / f"rendered_{name.replace(':', '_').replace('.', '_')}"
    if args.validation:  # never overwrite the held-out report with the validation one
        rdir = rdir.with_name(rdir.name + "_validation")
    rdir.mkdir(parents=True, exist_ok=True)

    def agent(o, k):
        return policy.act(o, k, True)

    backend = est.renderer.backend
    print(
        f"{args.model}: rendered pipeline {name} ({backend}), "
        f"{args.episodes} episodes, key {eval_key}",
        flush=True,
    )
    key = jax.random.PRNGKey(eval_key)
    rollouts = {}
    asked = [m.strip() for m in args.methods.split(",")]
    # name: (act, sees_state, oracle target); the agent always, in this order.
    table = {
        "agent": (agent, False, None),
        "random": (E.random_policy(env), False, None),
        "model_based": (E.make_model_based(env), True, None),
        "oracle_hand_eye": (None, False, "hand_eye"),
        "oracle": (None, False, "add"),
    }
    methods = [(m, *table[m]) for m in table if m == "agent" or m in asked]
    for m, act, sees_state, oracle in methods:
        t = time.time()
        r = rollout.rollout(
            env,
            act,
            key,
            args.episodes,
            est,
            video_dir=rdir / "videos" if (args.video and m == "agent") else None,
            video_episodes=args.video,
            sees_state=sees_state,
            oracle=oracle,
        )
        rollouts.setdefault("initial", r.initial)
        rollouts[m] = r
        print(f"  {m:14s} {time.time() - t:6.1f} s", flush=True)
    meta = _meta(
        args,
        argv,
        eval_key,
        f"{name}, rendered images",
        env.config.estimator_seed,
        {"color_sigma": est.color_sigma},
    )
    r = rollouts["agent"]
    meta.update(
        family=family,
        trained_on=env.config.estimator,
        image_estimator=name,
        pipeline=_PIPELINES.get(name, f"MuJoCo offscreen renderer + {name}"),
        valid_initial=float(r.initial.est_valid.mean()),
        valid_final=float(r.final.est_valid.mean()),
    )
    rep = R.build_report(env, rollouts, meta, multi_pose_k=args.multi_pose)
    if family == "marker" and args.table4_calibrations:
        n4 = args.viewpoints * args.table4_calibrations
        k4 = jax.random.PRNGKey(eval_key + 500_000)  # Table IV's own held-out poses
        r4 = rollout.rollout(env, agent, k4, n4, est)
        rep["table4"] = R.table_iv(env, {"initial": r4.initial, "agent": r4}, args.viewpoints)
        rep["table4"]["eval_key"] = eval_key + 500_000
    est.close()
    meta["seconds"] = time.time() - t0
    atomic_write_text(rdir / "report.json", json.dumps(rep, indent=2))
    md = R.to_markdown(rep, f"Evaluation report (rendered images, {name})", figures=False)
    extra = [
        "",
        "## Rendered pipeline",
        "",
        f"Every estimate comes from a rendered 640x480 image ({backend} backend, "
        f"colour noise σ {est.color_sigma}): {_PIPELINE_TEXT.get(name, name + '.')} "
        f"The agent was trained with the {_trained_on(policy.config.env)} only. Valid estimates: "
        f"{100 * meta['valid_initial']:.1f} % at the initial poses, "
        f"{100 * meta['valid_final']:.1f} % at the agent's final poses.",
    ]
    if args.video:
        extra += ["", f"Videos of the first {args.video} episodes: `videos/episode_XXX.mp4`."]
    atomic_write_text(rdir / "report.md", md + "\n".join(extra) + "\n")
    print(_summary_lines(rep))
    print(f"wrote {rdir}/report.md and report.json in {meta['seconds']:.0f} s")
    return 0


def _trained_on(cfg) -> str:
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


def _meta(args, argv, eval_key, estimator, estimator_seed, estimator_params) -> dict:
    """report.json's "meta": what was evaluated, with which keys and commands."""
    return {
        "model": str(args.model),
        "estimator": estimator,
        "estimator_seed": estimator_seed,
        "estimator_params": estimator_params,
        "episodes": args.episodes,
        "eval_seed": args.seed,
        "eval_key": eval_key,
        "validation": bool(args.validation),
        "command": "python eval.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:])),
        "train_command": _train_command(args.model),
    }


def _train_command(model: Path):
    p = model / "TRAIN_COMMAND"
    return p.read_text().strip() if p.exists() else None


def _summary_lines(rep):
    from squeeze_jax.evaluation.report import LABELS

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


def _ablation(args, policy, out) -> int:
    """Train each variant of ``args.ablation`` from the model's config and plot Fig. 8/9."""
    import dataclasses

    import jax
    import numpy as np

    import squeeze_jax as sj
    from squeeze_jax.evaluation import report as R
    from squeeze_jax.evaluation import rollouts as E
    from squeeze_jax.rl import training

    base = policy.config
    results = []
    for label, change in ABLATIONS[args.ablation]:
        env_kw = dict(change)
        if "step_r_deg" in env_kw:
            env_kw["step_r"] = float(np.deg2rad(env_kw.pop("step_r_deg")))
        cfg = dataclasses.replace(
            base,
            env=dataclasses.replace(base.env, **env_kw),
            sac=dataclasses.replace(base.sac, total_env_steps=args.ablation_steps),
        )
        slug = "".join(c if c.isascii() and c.isalnum() else "_" for c in label).strip("_")
        run_dir = out / "ablations" / args.ablation / slug
        print(f"ablation {args.ablation}: {label} -> {run_dir}", flush=True)
        training.run(cfg, run_dir, progress=True)
        pol = sj.load_policy(run_dir)
        env = sj.make_env(pol.config.env)
        key = jax.random.PRNGKey(E.EVAL_SEED_OFFSET + args.seed)
        rr = R.evaluate(
            env, {"agent": (lambda o, k, p=pol: p.act(o, k, True), False)}, key, args.episodes
        )
        et0, _ = E.hand_eye_errors(env, rr["initial"])
        et1, _ = E.hand_eye_errors(env, rr["agent"].final)
        results.append((label, run_dir, float(et0.mean() * 100), float(et1.mean() * 100)))
    _plot_ablation(args.ablation, results, out / f"ablation_{args.ablation}.png")
    lines = [
        f"# Ablation: {args.ablation} ({args.ablation_steps} env steps per run)",
        "",
        "| variant | hand-eye εt mean initial cm | with the agent cm |",
        "|---|---|---|",
        *[f"| {lab} | {a:.3f} | {b:.3f} |" for lab, _, a, b in results],
        "",
        f"![reward curves](ablation_{args.ablation}.png)",
    ]
    training.atomic_write_text(out / f"ablation_{args.ablation}.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def _plot_ablation(name, results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from squeeze_jax.evaluation.report import save_figure
    from squeeze_jax.rl.training import ema_curve, read_log

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label, run_dir, *_ in results:
        rows = read_log(run_dir / "log.jsonl")
        x = np.array([r["env_steps"] for r in rows])
        ax.plot(x, ema_curve([r["mean_return"] for r in rows], 0.8), label=label)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward (EMA 0.8)")
    ax.set_title(f"Ablation: {name} (paper Fig. {'8' if name == 'step_index' else '9'})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
