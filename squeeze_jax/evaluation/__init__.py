"""Evaluation: what a trained agent achieves, measured as the paper does (IV-C).

The modules, in the order an evaluation runs them:

* ``rollouts``: jitted rollouts of a policy or a baseline (random, the ground-truth
  oracles, the model-based planner) over held-out initial poses, and the errors of their
  single-pose calibrations (``hand_eye_errors``, ``end_effector_errors``, ``gripper_add``).
* ``rendered``: the same episodes with every estimate from a rendered image (host loop).
* ``tables``: Tables I-IV from the rollouts (``evaluate``, ``build_report``, ``table_iv``).
* ``paper``: the paper's numbers and the methods' names (``PAPER``, ``METHODS``, ``LABELS``).
* ``markdown``: report.md (``to_markdown``).
* ``figures``: ADD-threshold curves (Fig. 5), error distributions, an example trajectory,
  an ablation's reward curves.
* ``ablation``: Figs. 8 and 9, trained variants of a model compared (``run_ablation``).
* ``run``: a model's evaluation end to end, report files included (``run_surrogate``,
  ``run_rendered``; what ``eval.py`` runs).
* ``surrogate_study``: the rendered ArUco pipeline against the jitted ``marker``
  surrogate, pose by pose (``compare_surrogate``).
"""

from squeeze_jax.evaluation import (
    ablation,
    figures,
    markdown,
    paper,
    rendered,
    rollouts,
    run,
    surrogate_study,
    tables,
)
from squeeze_jax.evaluation.ablation import ABLATIONS, run_ablation
from squeeze_jax.evaluation.figures import (
    episode_states,
    plot_ablation,
    plot_add_curves,
    plot_distributions,
    plot_trajectory,
)
from squeeze_jax.evaluation.markdown import summary_lines, to_markdown
from squeeze_jax.evaluation.paper import LABELS, METHODS, PAPER, PAPER_NAMES
from squeeze_jax.evaluation.rollouts import (
    ACTION_NAMES,
    EVAL_SEED_OFFSET,
    VALIDATION_SEED_OFFSET,
    Rollout,
    end_effector_errors,
    greedy_neighbour,
    gripper_add,
    hand_eye_errors,
    make_model_based,
    make_oracle,
    predicted_add,
    random_policy,
    rollout,
)
from squeeze_jax.evaluation.run import (
    EvalError,
    EvalOptions,
    evaluation_env_config,
    run_rendered,
    run_surrogate,
)
from squeeze_jax.evaluation.surrogate_study import compare_surrogate
from squeeze_jax.evaluation.tables import build_report, evaluate, multi_pose, table_iv

__all__ = [
    # modules
    "ablation",
    "figures",
    "markdown",
    "paper",
    "rendered",
    "rollouts",
    "run",
    "surrogate_study",
    "tables",
    # rollouts and baselines
    "Rollout",
    "rollout",
    "hand_eye_errors",
    "end_effector_errors",
    "gripper_add",
    "random_policy",
    "make_oracle",
    "make_model_based",
    "greedy_neighbour",
    "predicted_add",
    "EVAL_SEED_OFFSET",
    "VALIDATION_SEED_OFFSET",
    "ACTION_NAMES",
    # tables, the paper's numbers, report.md
    "evaluate",
    "build_report",
    "multi_pose",
    "table_iv",
    "METHODS",
    "LABELS",
    "PAPER",
    "PAPER_NAMES",
    "to_markdown",
    "summary_lines",
    # figures
    "plot_add_curves",
    "plot_distributions",
    "plot_trajectory",
    "plot_ablation",
    "episode_states",
    # a model's evaluation and ablations
    "EvalOptions",
    "EvalError",
    "evaluation_env_config",
    "run_surrogate",
    "run_rendered",
    "ABLATIONS",
    "run_ablation",
    "compare_surrogate",
]
