"""Ablations (paper Figs. 8, 9): train variants of a model's configuration and compare them.

``ABLATIONS`` names each ablation's variants, ``(label, changes to the environment config)``;
``run_ablation`` trains every variant from the model's training config for a given number
of environment steps, evaluates each on the same held-out episodes, plots the reward
curves (``figures.plot_ablation``) and writes ``ablation_<name>.md``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from squeeze_jax.core.io import write_text
from squeeze_jax.evaluation.figures import plot_ablation
from squeeze_jax.evaluation.rollouts import EVAL_SEED_OFFSET, hand_eye_errors
from squeeze_jax.evaluation.tables import evaluate
from squeeze_jax.rl.env import make_env
from squeeze_jax.rl.policy import load_policy
from squeeze_jax.rl.runner import run

__all__ = ["ABLATIONS", "run_ablation"]

ABLATIONS = {
    # Fig. 8: with and without the step index in the state.
    "step_index": [("with n", {}), ("without n", {"include_step": False})],
    # Fig. 9: rotation 1/2/4° at 0.2 cm; translation 0.1/0.2/0.5/1.0 cm at 2°.
    "action_scale": [
        (f"δr {r}°, δt 0.2 cm", {"step_t": 0.002, "step_r_deg": r}) for r in (1.0, 2.0, 4.0)
    ]
    + [(f"δt {t} cm, δr 2°", {"step_t": t / 100, "step_r_deg": 2.0}) for t in (0.1, 0.5, 1.0)],
}


def run_ablation(
    name: str,
    policy,
    out: Path,
    *,
    steps: int = 20_000,
    seed: int = 0,
    episodes: int = 100,
    verbose: bool = True,
) -> list[str]:
    """Train each variant of ablation ``name`` from ``policy``'s config for ``steps``
    environment steps (in ``out/ablations/<name>/<variant>``), evaluate it on ``episodes``
    held-out episodes (evaluation seed ``seed``), and write ``out/ablation_<name>.png``
    (paper Fig. 8 / 9) and ``out/ablation_<name>.md``. Returns the Markdown's lines."""
    out = Path(out)
    base = policy.config
    results = []
    for label, change in ABLATIONS[name]:
        env_kw = dict(change)
        if "step_r_deg" in env_kw:
            env_kw["step_r"] = float(np.deg2rad(env_kw.pop("step_r_deg")))
        cfg = dataclasses.replace(
            base,
            env=dataclasses.replace(base.env, **env_kw),
            sac=dataclasses.replace(base.sac, total_env_steps=steps),
        )
        slug = "".join(c if c.isascii() and c.isalnum() else "_" for c in label).strip("_")
        run_dir = out / "ablations" / name / slug
        if verbose:
            print(f"ablation {name}: {label} -> {run_dir}", flush=True)
        run(cfg, run_dir, progress=True)
        pol = load_policy(run_dir)
        env = make_env(pol.config.env)
        key = jax.random.PRNGKey(EVAL_SEED_OFFSET + seed)
        rr = evaluate(env, {"agent": (lambda o, k, p=pol: p.act(o, k, True), False)}, key, episodes)
        et0, _ = hand_eye_errors(env, rr["initial"])
        et1, _ = hand_eye_errors(env, rr["agent"].final)
        results.append((label, run_dir, float(et0.mean() * 100), float(et1.mean() * 100)))
    plot_ablation(name, results, out / f"ablation_{name}.png")
    lines = [
        f"# Ablation: {name} ({steps} env steps per run)",
        "",
        "| variant | hand-eye εt mean initial cm | with the agent cm |",
        "|---|---|---|",
        *[f"| {lab} | {a:.3f} | {b:.3f} |" for lab, _, a, b in results],
        "",
        f"![reward curves](ablation_{name}.png)",
    ]
    write_text(out / f"ablation_{name}.md", "\n".join(lines) + "\n")
    return lines
