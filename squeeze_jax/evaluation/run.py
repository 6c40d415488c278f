"""A trained agent's evaluation, end to end (what ``eval.py`` runs): the held-out episodes,
every method's rollouts, report.json, report.md and the figures, on the jitted surrogate
(``run_surrogate``) or on rendered images (``run_rendered``).

Initial poses come from ``PRNGKey(EVAL_SEED_OFFSET + seed)`` (``VALIDATION_SEED_OFFSET``
with ``validation``), disjoint from the training keys and the estimator-tuning key; every
method starts from the same poses. Reports are written atomically (``core.io``). A problem
the caller can fix (an unknown image estimator, no OpenGL) raises ``EvalError`` with the
message a command line prints.

Example::

    from squeeze_jax.evaluation.run import EvalOptions, run_surrogate
    from squeeze_jax.rl.env import make_env
    from squeeze_jax.rl.policy import load_policy

    policy = load_policy("models/marker")
    opts = EvalOptions(model=Path("models/marker"), episodes=20)
    rep = run_surrogate(opts, policy, make_env(policy.config.env), Path("/tmp/marker-eval"))
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import jax

from squeeze_jax.core.io import write_text
from squeeze_jax.estimators.registry import family_of
from squeeze_jax.evaluation import rendered
from squeeze_jax.evaluation.figures import (
    episode_states,
    plot_add_curves,
    plot_distributions,
    plot_trajectory,
)
from squeeze_jax.evaluation.markdown import rendered_section, to_markdown, trained_on
from squeeze_jax.evaluation.rollouts import (
    EVAL_SEED_OFFSET,
    VALIDATION_SEED_OFFSET,
    make_model_based,
    make_oracle,
    random_policy,
)
from squeeze_jax.evaluation.tables import build_report, evaluate, table_iv
from squeeze_jax.perception import aruco, image_estimators, render
from squeeze_jax.perception.image_estimators import CollectError, resolve

__all__ = [
    "EvalError",
    "EvalOptions",
    "DEFAULT_IMAGE_ESTIMATOR",
    "SURROGATE_METHODS",
    "RENDERED_METHODS",
    "PIPELINES",
    "evaluation_env_config",
    "cell_meta",
    "report_meta",
    "train_command",
    "run_surrogate",
    "image_estimator_name",
    "run_rendered",
]

# The image estimator ``run_rendered`` uses for a model of each family.
DEFAULT_IMAGE_ESTIMATOR = {
    "marker": "marker",
    "keypoint": "keypoint_cnn",
    "depth": "keypoint_cnn_rgbd",
}
# The methods besides the initial pose, on the surrogate and on rendered images (where
# the oracles render all 12 neighbours at every step).
SURROGATE_METHODS = ("agent", "agent_sampled", "random", "oracle", "oracle_hand_eye", "model_based")
RENDERED_METHODS = ("agent", "random", "model_based", "oracle_hand_eye")
# report.json's meta.pipeline of a rendered report, per image estimator.
PIPELINES = {
    "marker": "MuJoCo offscreen renderer + cv2.aruco + cv2.solvePnP (IPPE_SQUARE)",
    "keypoint_cnn": "MuJoCo offscreen renderer + the keypoint network + PnP",
    "keypoint_cnn_tta": "MuJoCo offscreen renderer + the keypoint network averaged over 16 "
    "window shifts + PnP",
    "keypoint_cnn_rgbd": "MuJoCo offscreen renderer (RGB-D) + the keypoint network + PnP + "
    "ICP on the depth (small_gicp)",
}


class EvalError(Exception):
    """An evaluation that cannot run as asked; the message says why (and what to do)."""


@dataclass(frozen=True)
class EvalOptions:
    """What to evaluate and how (``eval.py``'s flags).

    ``model``: the run folder (for the report's meta and its TRAIN_COMMAND); ``methods``:
    the methods besides the initial pose (``paper.METHODS``); ``multi_pose``: poses per
    calibration in Table III; ``viewpoints`` and ``table4_calibrations``: Table IV (marker
    family; 0 calibrations skips it); ``image_estimator``, ``keypoint_weights`` and
    ``video`` (episodes with an MP4): the rendered path; ``command``: the command line the
    report records.
    """

    model: Path
    episodes: int = 100
    seed: int = 0
    validation: bool = False
    methods: tuple[str, ...] = SURROGATE_METHODS
    multi_pose: int = 10
    viewpoints: int = 20
    table4_calibrations: int = 20
    image_estimator: str | None = None
    keypoint_weights: Path | None = None
    video: int = 0
    command: str = ""

    @property
    def eval_key(self) -> int:
        """The seed of the episodes' key, ``PRNGKey(eval_key)``."""
        offset = VALIDATION_SEED_OFFSET if self.validation else EVAL_SEED_OFFSET
        return offset + self.seed


def evaluation_env_config(cfg):
    """The environment an agent is evaluated in: its training one, except that an agent
    trained on a distilled surrogate's systematic field alone (``noise`` / ``failures``
    scaled) is evaluated on the surrogate as fitted, so that its episodes (whose resets
    redraw invalid estimates) and estimates are every agent's on that surrogate. Returns
    (config, the scales dropped)."""
    if cfg.estimator != "distilled":
        return cfg, {}
    p = dict(cfg.estimator_params)
    scaled = {k: p.pop(k) for k in ("noise", "failures") if k in p}
    if not scaled:
        return cfg, {}
    return dataclasses.replace(cfg, estimator_params=tuple(sorted(p.items()))), scaled


def train_command(model: Path):
    """The command that trained ``model`` (its TRAIN_COMMAND file), or ``None``."""
    p = Path(model) / "TRAIN_COMMAND"
    return p.read_text().strip() if p.exists() else None


def cell_meta(env, model=None) -> dict | None:
    """report.json's ``meta.cell`` of an agent trained in a cell (``env.config.cell``):
    its name, the file it was evaluated from (the run's ``cell.yaml``), the file the run
    trained with (``trained_with``: ``model``'s config.json), image size, marker side and
    ``view_sha256``; ``None`` for the shipped scene (no key in the report)."""
    if env.config.cell is None:
        return None
    from squeeze_jax.rl.run_config import read_config
    from squeeze_jax.robot.cell import load_cell
    from squeeze_jax.robot.view import view_sha256

    cell = load_cell(env.config.cell, check=False)
    cfg_path = None if model is None else Path(model) / "config.json"
    trained = read_config(cfg_path).env.cell if cfg_path and cfg_path.is_file() else None
    return {
        "name": cell.name,
        "file": str(env.config.cell),
        "trained_with": None if trained is None else str(trained),
        "image_size": [int(v) for v in env.scene.image_size],
        "marker_side": float(env.scene.marker_side),
        "view_sha256": view_sha256(env.scene),
    }


def report_meta(opts: EvalOptions, estimator, estimator_seed, estimator_params, cell=None) -> dict:
    """report.json's "meta": what was evaluated, with which keys and commands (and
    ``cell``, ``cell_meta``'s, where the agent trained in one)."""
    meta = {
        "model": str(opts.model),
        "estimator": estimator,
        "estimator_seed": estimator_seed,
        "estimator_params": estimator_params,
        "episodes": opts.episodes,
        "eval_seed": opts.seed,
        "eval_key": opts.eval_key,
        "validation": bool(opts.validation),
        "command": opts.command,
        "train_command": train_command(opts.model),
    }
    if cell is not None:
        meta["cell"] = cell
    return meta


def run_surrogate(opts: EvalOptions, policy, env, out: Path, *, verbose: bool = True) -> dict:
    """Evaluate ``policy`` on ``env``'s jitted estimator: every method of ``opts.methods``
    over the same held-out episodes (one compiled rollout), Tables I-III, Table IV for the
    marker family, and the three figures. Writes ``out/report.json``, ``out/report.md``,
    ``add_threshold.png``, ``error_distributions.png`` and (with the agent)
    ``trajectory.png``; returns the report."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env_cfg = env.config
    methods = list(opts.methods)
    t0 = time.time()
    eval_key = opts.eval_key
    key = jax.random.PRNGKey(eval_key)
    builders = {
        "agent": (lambda o, k: policy.act(o, k, True), False),
        "agent_sampled": (lambda o, k: policy.act(o, k, False), False),
        "random": (random_policy(env), False),
        "oracle": (make_oracle(env), True),
        "oracle_hand_eye": (make_oracle(env, "hand_eye"), True),
        "model_based": (make_model_based(env), True),
    }
    if verbose:
        print(
            f"{opts.model}: estimator {env_cfg.estimator} (seed {env_cfg.estimator_seed}), "
            f"{opts.episodes} {'validation' if opts.validation else 'held-out'} episodes, "
            f"key {eval_key}",
            flush=True,
        )
    t = time.time()
    rollouts = evaluate(env, {m: builders[m] for m in methods}, key, opts.episodes)
    if verbose:
        print(f"  {', '.join(methods)}: {time.time() - t:.1f} s (one compiled rollout)", flush=True)
    meta = report_meta(
        opts,
        env_cfg.estimator,
        env_cfg.estimator_seed,
        dict(env_cfg.estimator_params),
        cell=cell_meta(env, opts.model),
    )
    rep = build_report(env, rollouts, meta, multi_pose_k=opts.multi_pose)
    family = family_of(env_cfg.estimator, env_cfg.estimator_params)
    if family == "marker" and "agent" in methods and opts.table4_calibrations:
        t = time.time()
        n4 = opts.viewpoints * opts.table4_calibrations
        k4 = jax.random.PRNGKey(eval_key + 500_000)  # its own held-out poses
        r4 = evaluate(env, {"agent": builders["agent"]}, k4, n4)
        rep["table4"] = table_iv(env, r4, opts.viewpoints)
        rep["table4"]["eval_key"] = eval_key + 500_000
        if verbose:
            print(f"  table IV       {time.time() - t:6.1f} s ({n4} episodes)", flush=True)
    plot_add_curves(env, rollouts, out / "add_threshold.png")
    plot_distributions(env, rollouts, out / "error_distributions.png")
    if "agent" in methods:
        steps = episode_states(env, builders["agent"][0], key, episode=0)
        plot_trajectory(env, steps, out / "trajectory.png")
    meta["seconds"] = time.time() - t0
    write_text(out / "report.json", json.dumps(rep, indent=2))
    md = to_markdown(rep)
    write_text(out / "report.md", md + "\n")
    return rep


def image_estimator_name(env, model: Path, image_estimator: str | None = None) -> str:
    """The image estimator a rendered evaluation of ``model`` (in ``env``) uses:
    ``image_estimator`` if given, else the one a distilled surrogate was distilled from, the
    one a rendered-in-the-loop model was trained with, or the family's default. A name from
    a file is looked up among the registered image estimators and never imported; a name
    that is not registered, or none, raises ``EvalError`` naming where it came from."""
    family = family_of(env.config.estimator, env.config.estimator_params)
    default = DEFAULT_IMAGE_ESTIMATOR.get(family)
    origin = "--image-estimator"
    if env.config.estimator == "distilled":  # the estimator it was distilled from
        from squeeze_jax.distill.model import load

        sur = load(dict(env.config.estimator_params)["path"])
        default, origin = sur.config.get("spec"), f"{Path(sur.folder) / 'config.json'}: spec"
    if env.config.estimator == "rendered":  # the estimator it was trained with
        default = dict(env.config.estimator_params)["image_estimator"]
        origin = f"{Path(model) / 'config.json'}: env.estimator_params.image_estimator"
    name = image_estimator or default
    if image_estimator:
        origin = "--image-estimator"
    if name is not None and name not in image_estimators.IMAGE_ESTIMATORS:
        try:  # through the registry only: a name from a file never imports code
            resolve(name)
        except CollectError as e:
            msg = str(e).removeprefix("image estimator: ")
            raise EvalError(f"{origin}: {msg}") from None
    if name is None:
        raise EvalError(
            f"{model} uses {family!r}; choose an image estimator with "
            f"--image-estimator ({', '.join(image_estimators.IMAGE_ESTIMATORS)})"
        )
    return name


def run_rendered(
    opts: EvalOptions, policy, env, out: Path, *, verbose: bool = True
) -> tuple[dict, Path]:
    """Evaluate ``policy`` with every estimate from a rendered image
    (``image_estimator_name``): the initial pose, the agent and ``opts.methods`` (random,
    model_based, the oracles) on the same held-out episodes, and Table IV's calibrations
    for marker models. Writes report.json and report.md (and with ``opts.video`` the first
    episodes' MP4s under ``videos/``) to ``out/rendered/`` (marker) or
    ``out/rendered_<NAME>/``, ``_validation`` appended for validation episodes; returns the
    report and that folder."""
    out = Path(out)
    family = family_of(env.config.estimator, env.config.estimator_params)
    name = image_estimator_name(env, opts.model, opts.image_estimator)
    try:
        render.gl_backend()
    except render.RenderError as e:
        raise EvalError(str(e)) from None
    t0 = time.time()
    eval_key = opts.eval_key
    if name == "marker":
        est = aruco.RenderedMarker(env.scene, strict=True)
        rdir = out / "rendered"
    else:
        kw = {} if opts.keypoint_weights is None else {"weights": opts.keypoint_weights}
        try:
            if name in image_estimators.IMAGE_ESTIMATORS:
                img_est = image_estimators.image_estimator(name, **kw)
            else:
                img_est = resolve(name)
        except (FileNotFoundError, ValueError) as e:
            raise EvalError(str(e)) from None
        est = image_estimators.RenderedEstimator(env.scene, img_est, strict=True)
        rdir = out / f"rendered_{name.replace(':', '_').replace('.', '_')}"
    if opts.validation:  # never overwrite the held-out report with the validation one
        rdir = rdir.with_name(rdir.name + "_validation")
    rdir.mkdir(parents=True, exist_ok=True)

    def agent(o, k):
        return policy.act(o, k, True)

    backend = est.renderer.backend
    if verbose:
        print(
            f"{opts.model}: rendered pipeline {name} ({backend}), "
            f"{opts.episodes} episodes, key {eval_key}",
            flush=True,
        )
    key = jax.random.PRNGKey(eval_key)
    rollouts = {}
    asked = list(opts.methods)
    # name: (act, sees_state, oracle target); the agent always, in this order.
    table = {
        "agent": (agent, False, None),
        "random": (random_policy(env), False, None),
        "model_based": (make_model_based(env), True, None),
        "oracle_hand_eye": (None, False, "hand_eye"),
        "oracle": (None, False, "add"),
    }
    methods = [(m, *table[m]) for m in table if m == "agent" or m in asked]
    for m, act, sees_state, oracle in methods:
        t = time.time()
        r = rendered.rollout(
            env,
            act,
            key,
            opts.episodes,
            est,
            video_dir=rdir / "videos" if (opts.video and m == "agent") else None,
            video_episodes=opts.video,
            sees_state=sees_state,
            oracle=oracle,
        )
        rollouts.setdefault("initial", r.initial)
        rollouts[m] = r
        if verbose:
            print(f"  {m:14s} {time.time() - t:6.1f} s", flush=True)
    meta = report_meta(
        opts,
        f"{name}, rendered images",
        env.config.estimator_seed,
        {"color_sigma": est.color_sigma},
        cell=cell_meta(env, opts.model),
    )
    r = rollouts["agent"]
    meta.update(
        family=family,
        trained_on=env.config.estimator,
        image_estimator=name,
        pipeline=PIPELINES.get(name, f"MuJoCo offscreen renderer + {name}"),
        valid_initial=float(r.initial.est_valid.mean()),
        valid_final=float(r.final.est_valid.mean()),
    )
    rep = build_report(env, rollouts, meta, multi_pose_k=opts.multi_pose)
    if family == "marker" and opts.table4_calibrations:
        n4 = opts.viewpoints * opts.table4_calibrations
        k4 = jax.random.PRNGKey(eval_key + 500_000)  # Table IV's own held-out poses
        r4 = rendered.rollout(env, agent, k4, n4, est)
        rep["table4"] = table_iv(env, {"initial": r4.initial, "agent": r4}, opts.viewpoints)
        rep["table4"]["eval_key"] = eval_key + 500_000
    est.close()
    meta["seconds"] = time.time() - t0
    write_text(rdir / "report.json", json.dumps(rep, indent=2))
    md = to_markdown(rep, f"Evaluation report (rendered images, {name})", figures=False)
    extra = rendered_section(
        name,
        backend,
        est.color_sigma,
        trained_on(policy.config.env),
        meta["valid_initial"],
        meta["valid_final"],
        opts.video,
        image_size=tuple(env.scene.image_size),
    )
    write_text(rdir / "report.md", md + "\n".join(extra) + "\n")
    return rep, rdir
