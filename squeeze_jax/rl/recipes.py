"""Training recipes: the presets of train.py and the run settings an estimator or a cell implies.

``PRESETS`` holds the two recipes (``shipped``: the agents in models/; ``paper``: the paper's
IV-B setting); ``estimator_params`` assembles ``EnvConfig.estimator_params`` for a
registered name; ``cell_settings`` gives the ``EnvConfig`` fields a run takes from a cell
file (its episode box, observation reference and step sizes).

Example::

    from squeeze_jax.rl import recipes
    recipes.PRESETS["paper"]["steps"]                               # 20000
    recipes.estimator_params("distilled", path="models/distilled/marker")
    # (('path', 'models/distilled/marker'),)
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from squeeze_jax.rl.env import EnvConfig
from squeeze_jax.robot.cell import load_cell

__all__ = ["PRESETS", "estimator_params", "cell_settings"]

PRESETS = {
    # The recipe of the agents in models/ (models/README.md: chosen on validation episodes).
    "shipped": {
        "steps": 100_000,
        "updates_per_step": 2,
        "reward_points": lambda family: "end_effector" if family == "depth" else "base",
    },
    # The paper's setting (IV-B): 20k environment steps, one update per vectorised step.
    "paper": {"steps": 20_000, "updates_per_step": 1, "reward_points": "end_effector"},
}


def estimator_params(estimator: str, params=(), *, path=None, image_estimator=None) -> tuple:
    """``EnvConfig.estimator_params`` of the registered ``estimator``: the ``(key, value)``
    overrides ``params``, plus ``path`` (the surrogate's folder) for "distilled" and
    ``image_estimator`` (a registered name) for "rendered", as sorted pairs."""
    params = dict(params)
    if estimator == "distilled":
        params["path"] = str(path)
    if estimator == "rendered":
        params["image_estimator"] = str(image_estimator)
    return tuple(sorted(params.items()))


def cell_settings(cell_arg, step_t: float | None = None, step_r: float | None = None) -> dict:
    """The ``EnvConfig`` fields of a run in the cell ``cell_arg`` (a cell file or a shipped
    cell's name, ``load_cell``): ``cell`` (recorded as given, or for a shipped cell's name
    its file's path relative to the working directory), ``ranges`` (its episode box),
    ``obs_ref_rpy_R`` where it differs from the default, and ``step_t`` / ``step_r``: the
    cell's where the given ones are ``None``."""
    cell = load_cell(cell_arg)
    # Recorded as given (a path relative to where train.py runs), or for a shipped
    # cell's name, the path of its file relative to here.
    given = cell_arg if Path(cell_arg).exists() else os.path.relpath(cell.path)
    kw = {"cell": given, "ranges": cell.ranges}
    ref = EnvConfig().obs_ref_rpy_R
    if np.abs(np.subtract(cell.obs_ref_rpy_R, ref)).max() > 1e-9:
        kw["obs_ref_rpy_R"] = cell.obs_ref_rpy_R
    kw["step_t"] = cell.step_t if step_t is None else step_t
    kw["step_r"] = cell.step_r if step_r is None else step_r
    return kw
