"""Train a SAC-Discrete pose-tuning agent (paper IV-B) on the jitted simulator: the command line.

    python train.py                                  # the shipped depth recipe (~3 min, CPU)
    python train.py --preset paper                   # the paper's 20k-step setting
    python train.py --estimator keypoint --out models/keypoint
    python train.py --estimator distilled --estimator-path models/distilled/marker
    python train.py --estimator rendered --image-estimator marker --steps 4000
    python train.py --out models/depth --resume      # continue an interrupted run

Presets (explicit flags win): ``shipped`` (default), the recipe of the agents in models/:
100k environment steps, 2 updates per vectorised step, and the ``base`` reward points for
every family but depth (models/README.md says how it was chosen); ``paper``: 20k steps,
1 update per step, the gripper's points (paper IV-B).

``--estimator distilled`` trains on a surrogate that ``distill.py`` fitted to an image
estimator, in the run's cell: one distilled in another cell (``distill.py --cell``, or
without it the shipped Gen3 Lite scene) is refused. ``--estimator rendered`` renders every
estimate in the loop with the real image estimator (slow: for short comparison runs).

Writes models/<run>/: config.json, checkpoint.msgpack (after every chunk, atomically),
log.jsonl, reward_curve.png and policy.msgpack. A thin CLI over squeeze_jax.rl (``run``,
the presets of ``rl.recipes``); installed as ``squeeze-train``, and ``python train.py`` runs
the same ``main``.

--resume continues with the run's config.json: a flag given on the command line whose value
differs from config.json's is refused (flags not given are not compared; --out and
--no-progress are fine). Every file is checked before anything is written: a checkpoint that
is unreadable, of another configuration or non-finite is refused, and a finished run is left
as it is. A chunk that diverges (non-finite parameters) stops the run with the last finite
checkpoint kept; policy.msgpack is only written from a finite state.
"""

from __future__ import annotations

import argparse
import ast
import os
import sys
from pathlib import Path

import numpy as np

from squeeze_jax import estimators
from squeeze_jax.perception.image_estimators import CollectError, import_image_estimator
from squeeze_jax.rl import recipes, sac
from squeeze_jax.rl.env import EnvConfig
from squeeze_jax.rl.run_config import RunConfig, config_diff, read_config
from squeeze_jax.rl.runner import run


def _param(s: str):
    if "=" not in s:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {s!r}")
    k, v = s.split("=", 1)
    try:
        return k, float(ast.literal_eval(v))
    except (ValueError, SyntaxError) as e:
        raise argparse.ArgumentTypeError(f"{k}: {v!r} is not a number") from e


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    g = ap.add_argument_group("environment and estimator")
    g.add_argument(
        "--estimator",
        default="depth",
        choices=sorted(estimators.names()),
        help="estimator family (default: depth, the DenseFusion-like surrogate), "
        "distilled (with --estimator-path) or rendered (with --image-estimator)",
    )
    g.add_argument(
        "--estimator-path",
        type=Path,
        default=None,
        help="with --estimator distilled: the folder distill.py wrote",
    )
    g.add_argument(
        "--image-estimator",
        default=None,
        metavar="NAME|module:function",
        help="with --estimator rendered: the image estimator run on every rendered frame",
    )
    g.add_argument(
        "--estimator-seed",
        type=int,
        default=0,
        help="which 'network instance' (bias fields) of the family (default 0)",
    )
    g.add_argument(
        "--estimator-param",
        type=_param,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a physics parameter of the estimator, e.g. sigma_px=2.0 "
        "(repeatable; see squeeze_jax.estimators.*Params)",
    )
    g.add_argument(
        "--step-t",
        type=float,
        default=None,
        help="translation step in metres (default: the family's, 0.002)",
    )
    g.add_argument(
        "--step-r-deg",
        type=float,
        default=None,
        help="rotation step in degrees (default: the family's, paper IV-F2)",
    )
    g.add_argument(
        "--rotation-mode",
        choices=["euler", "base"],
        default="euler",
        help="euler: add to the commanded rpy (authors' code); base: rotate about "
        "the base axes (paper text)",
    )
    g.add_argument("--max-steps", type=int, default=10, help="actions per episode (default 10)")
    g.add_argument(
        "--cell",
        default=None,
        help="a cell file (YAML: arm, camera, target, boxes; docs/cell.md) or a shipped "
        "cell's name (gen3_lite, ur5e); default: the Gen3 Lite scene. Its episode box and "
        "step sizes become the run's (explicit --step-t/--step-r-deg win)",
    )
    g.add_argument(
        "--kinematics",
        choices=("chain", "mjx"),
        default="chain",
        help="FK/Jacobian backend: the compiled chain (default) or mjx.kinematics",
    )
    g.add_argument(
        "--no-step-index",
        action="store_true",
        help="drop n from the state (the paper's Fig. 8 ablation)",
    )
    g.add_argument(
        "--reward-points",
        choices=["end_effector", "workspace", "base"],
        default=None,
        help="points of the reward's ADD: the gripper's (paper), a grid over the robot's "
        "workspace or the base origin, carried by the estimated calibration "
        "(see EnvConfig.reward_points; default: the preset's)",
    )
    ap.add_argument(
        "--reward",
        choices=["paper", "log_ratio"],
        default=None,
        help="paper: Eq. 2-3's discrete reward at the stop; log_ratio: every move earns "
        "log(ADD before / after) (see EnvConfig.reward; default: the preset's)",
    )
    g = ap.add_argument_group("SAC-Discrete")
    g.add_argument(
        "--preset",
        choices=sorted(recipes.PRESETS),
        default="shipped",
        help="shipped (default): the models/ agents' recipe; paper: the paper's 20k steps",
    )
    g.add_argument(
        "--steps",
        type=int,
        default=None,
        help="environment steps, summed over envs (shipped: 100k; paper: 20k)",
    )
    g.add_argument("--num-envs", type=int, default=8, help="parallel arms (default 8)")
    g.add_argument(
        "--chunk-steps",
        type=int,
        default=250,
        help="vectorised steps per jitted chunk; logs and checkpoints between chunks",
    )
    g.add_argument("--batch-size", type=int, default=128)
    g.add_argument("--buffer-size", type=int, default=100_000)
    g.add_argument("--lr", type=float, default=5e-4, help="actor, critic and alpha learning rate")
    g.add_argument("--gamma", type=float, default=0.99)
    g.add_argument("--tau", type=float, default=0.01, help="Polyak factor of the target critics")
    g.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    g.add_argument(
        "--learning-starts", type=int, default=1000, help="random-action steps before updates start"
    )
    g.add_argument(
        "--updates-per-step",
        type=int,
        default=None,
        help="gradient updates per vectorised env step (shipped: 2; paper: 1)",
    )
    g.add_argument(
        "--target-entropy",
        type=float,
        default=None,
        help="entropy target in nats (default 0.5 log 13; the authors used -13, "
        "which a categorical policy cannot reach)",
    )
    g.add_argument("--init-alpha", type=float, default=0.2)
    g = ap.add_argument_group("run")
    g.add_argument("--seed", type=int, default=0, help="training seed")
    g.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run directory (default: models/<estimator>-seed<seed>)",
    )
    g.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its checkpoint with its config.json; a flag "
        "given with another value is refused; a finished run is left as it is",
    )
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def family_of_args(args) -> str:
    """The family whose recipe applies: the estimator's, the distilled one's, or the
    rendered image estimator's."""
    return estimators.family_of(args.estimator, estimator_params(args))


def apply_preset(args) -> None:
    """Fill the flags left unset from ``args.preset`` (explicit flags win)."""
    p = recipes.PRESETS[args.preset]
    if args.steps is None:
        args.steps = p["steps"]
    if args.updates_per_step is None:
        args.updates_per_step = p["updates_per_step"]
    if args.reward is None:
        args.reward = p.get("reward", "paper")
    if args.reward_points is None:
        rp = p["reward_points"]
        args.reward_points = rp if isinstance(rp, str) else rp(family_of_args(args))


def estimator_params(args) -> tuple:
    """``EnvConfig.estimator_params`` of the command line (``recipes.estimator_params``)."""
    return recipes.estimator_params(
        args.estimator,
        args.estimator_param,
        path=args.estimator_path,
        image_estimator=args.image_estimator,
    )


def config_from_args(args) -> RunConfig:
    """The ``RunConfig`` the command line's flags give (``apply_preset`` first)."""
    cell_kw = {}
    step_t = args.step_t
    step_r = None if args.step_r_deg is None else float(np.deg2rad(args.step_r_deg))
    if args.cell is not None:
        # The cell's episode box and step sizes become the run's (explicit steps win).
        cell_kw = recipes.cell_settings(args.cell, step_t, step_r)
        step_t, step_r = cell_kw.pop("step_t"), cell_kw.pop("step_r")
    env = EnvConfig(
        **cell_kw,
        kinematics=args.kinematics,
        estimator=args.estimator,
        estimator_seed=args.estimator_seed,
        estimator_params=estimator_params(args),
        step_t=step_t,
        step_r=step_r,
        rotation_mode=args.rotation_mode,
        max_steps=args.max_steps,
        include_step=not args.no_step_index,
        reward_points=args.reward_points,
        reward=args.reward,
    )
    s = sac.SACConfig(
        total_env_steps=args.steps,
        num_envs=args.num_envs,
        chunk_steps=args.chunk_steps,
        batch_size=args.batch_size,
        buffer_size=args.buffer_size,
        actor_lr=args.lr,
        critic_lr=args.lr,
        alpha_lr=args.lr,
        gamma=args.gamma,
        tau=args.tau,
        hidden=tuple(args.hidden),
        learning_starts=args.learning_starts,
        updates_per_step=args.updates_per_step,
        target_entropy=args.target_entropy,
        init_alpha=args.init_alpha,
    )
    return RunConfig(env, s, args.seed)


# The config fields (dotted, as squeeze_jax.rl.config_diff names them; a field covers
# its sub-fields) that each flag sets: --resume refuses a flag given on the command line
# whose fields differ from the run's config.json. A flag in neither table is refused too.
FLAG_FIELDS = {
    "estimator": ("env.estimator",),
    "estimator_path": ("env.estimator_params.path",),
    "image_estimator": ("env.estimator_params.image_estimator",),
    "estimator_seed": ("env.estimator_seed",),
    "estimator_param": ("env.estimator_params",),  # its keys other than the two above
    "step_t": ("env.step_t",),
    "step_r_deg": ("env.step_r",),
    "rotation_mode": ("env.rotation_mode",),
    "max_steps": ("env.max_steps",),
    "cell": ("env.cell", "env.ranges", "env.obs_ref_rpy_R", "env.step_t", "env.step_r"),
    "kinematics": ("env.kinematics",),
    "no_step_index": ("env.include_step",),
    "reward_points": ("env.reward_points",),
    "reward": ("env.reward",),
    "preset": ("sac.total_env_steps", "sac.updates_per_step", "env.reward_points", "env.reward"),
    "steps": ("sac.total_env_steps",),
    "num_envs": ("sac.num_envs",),
    "chunk_steps": ("sac.chunk_steps",),
    "batch_size": ("sac.batch_size",),
    "buffer_size": ("sac.buffer_size",),
    "lr": ("sac.actor_lr", "sac.critic_lr", "sac.alpha_lr"),
    "gamma": ("sac.gamma",),
    "tau": ("sac.tau",),
    "hidden": ("sac.hidden",),
    "learning_starts": ("sac.learning_starts",),
    "updates_per_step": ("sac.updates_per_step",),
    "target_entropy": ("sac.target_entropy",),
    "init_alpha": ("sac.init_alpha",),
    "seed": ("seed",),
}
RESUME_FLAGS = {"resume", "out", "no_progress"}  # fine with --resume, whatever their values


def explicit_flags(argv) -> set[str]:
    """The dests of the flags given in ``argv`` (``None``: ``sys.argv``), whatever their
    values: a second parse in which every default is ``SUPPRESS`` keeps only those."""
    ap = parser()
    for action in ap._actions:  # (set_defaults would put SUPPRESS in the namespace)
        action.default = argparse.SUPPRESS
    return set(vars(ap.parse_args(argv)))


def resume_conflicts(given: set[str], cfg, disk) -> list[str]:
    """``--flag (field: VALUE given, VALUE in config.json)`` for each flag in ``given`` that
    sets a field where ``cfg`` (from the command line) and ``disk`` (config.json) differ."""
    diff = config_diff(disk, cfg)
    cell = diff.get("env.cell", (None, None))
    if all(isinstance(c, str) for c in cell) and os.path.realpath(cell[0]) == os.path.realpath(
        cell[1]
    ):
        del diff["env.cell"]  # the same file, spelt another way
    out = []
    for dest in sorted(given - RESUME_FLAGS):
        flag = "--" + dest.replace("_", "-")
        if dest not in FLAG_FIELDS:
            out.append(f"{flag} (not compared with config.json: give it without --resume)")
            continue
        hit = [
            f"{k}: {b!r} given, {a!r} in config.json"
            for k, (a, b) in diff.items()
            if any(k == f or k.startswith(f + ".") for f in FLAG_FIELDS[dest])
            and not (
                dest == "estimator_param" and k.rsplit(".", 1)[-1] in ("path", "image_estimator")
            )
        ]
        if hit:
            out.append(f"{flag} ({'; '.join(hit)})")
    return out


def check_surrogate_cell(cfg) -> None:
    """Refuse (``SurrogateError``, a ``ValueError``) a distilled surrogate fitted in another
    cell than the run's (``--cell``, or the shipped Gen3 Lite scene without it):
    ``distill.cell.check_scene``, before anything is written."""
    from squeeze_jax.distill import cell as D
    from squeeze_jax.distill.model import load

    path = dict(cfg.env.estimator_params)["path"]
    where = "the shipped Gen3 Lite scene" if cfg.env.cell is None else f"cell {cfg.env.cell}"
    D.check_scene(
        load(path).config,
        D.scene_of(cfg.env.cell, check=True),
        where=f"--estimator-path {path}",
        scene_name=f"the run's {where}" + ("" if cfg.env.cell else " (no --cell)"),
        cell_file=cfg.env.cell,
    )


def main(argv=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    ap = parser()
    args = ap.parse_args(argv)
    if args.estimator == "distilled" and args.estimator_path is None:
        ap.error("--estimator distilled needs --estimator-path (a folder from distill.py)")
    if args.estimator != "distilled" and args.estimator_path is not None:
        ap.error("--estimator-path goes with --estimator distilled")
    if args.estimator == "rendered" and not args.image_estimator:
        ap.error("--estimator rendered needs --image-estimator NAME|module:function")
    if args.estimator != "rendered" and args.image_estimator:
        ap.error("--image-estimator goes with --estimator rendered")
    if args.image_estimator and ":" in args.image_estimator:
        # The user's own module:function, named on this command line: imported and
        # registered for this process (a name in a run's config.json is never imported).
        try:
            import_image_estimator(args.image_estimator)
        except CollectError as e:
            ap.error(f"--image-estimator: {e}")
    out = args.out or Path("models") / f"{args.estimator}-seed{args.seed}"
    try:
        apply_preset(args)
        cfg = config_from_args(args)
        if args.resume and (out / "config.json").exists():
            given = explicit_flags(argv)
            bad = resume_conflicts(given, cfg, read_config(out / "config.json"))
            if bad:
                ap.error(
                    f"--resume: flags that disagree with {out / 'config.json'} (a resumed run "
                    "keeps its configuration: drop them, or train anew in another --out): "
                    + ", ".join(bad)
                )
        if not args.resume:
            cfg.validate()
            estimators.make(args.estimator, args.estimator_seed, **dict(estimator_params(args)))
            if args.estimator == "distilled":
                check_surrogate_cell(cfg)
    except ValueError as e:
        ap.error(str(e))
    try:
        # On --resume the run's config.json is the configuration (checked above).
        run(None if args.resume else cfg, out, resume=args.resume, progress=not args.no_progress)
    except (
        FileExistsError,
        FileNotFoundError,
        PermissionError,
        ValueError,
        FloatingPointError,
    ) as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    return 0
