"""Plan a calibration: which tool poses to visit (``plan_poses``), by the camera-pose
covariance the pixel refinement predicts for them; ``files`` writes a plan for a robot
program (``plan.yaml``, ``plan.json``) and its preview picture.

- ``candidates``: poses drawn in the cell's box, solved by IK and checked;
- ``information``: each image's 12x12 block of the refinement's normal matrix;
- ``greedy``: next-best-view with exchange passes on the camera block;
- ``order``: a short joint-space visiting order;
- ``prediction``: the error bar a set of poses predicts (``predict_error``);
- ``error_model``: per-pose error models (a distilled surrogate's);
- ``plan``: ``plan_poses`` and the ``Plan`` it returns.
"""

from squeeze_jax.calibration.planning.plan import (
    MIN_POSES,
    Plan,
    PlanError,
    default_target,
    draw_candidates,
    error_bar,
    plan_poses,
    predict_error,
    surrogate_error_model,
)

__all__ = [
    "MIN_POSES",
    "Plan",
    "PlanError",
    "default_target",
    "draw_candidates",
    "error_bar",
    "plan_poses",
    "predict_error",
    "surrogate_error_model",
]
