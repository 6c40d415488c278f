"""Per-pose error models for the planner: how much less an image at a pose brings.

``surrogate_error_model(DIR)`` turns a distilled surrogate (``distill.py``) into the
relative error ``plan_poses`` divides each pose's information by (squared).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import jax.numpy as jnp

__all__ = ["surrogate_error_model"]


def surrogate_error_model(path) -> Callable:
    """See ``_surrogate_error_model``; one function per folder, so that a plan compiled
    for it is reused."""
    return _surrogate_error_model(str(Path(path).resolve()))


@functools.lru_cache(maxsize=8)
def _surrogate_error_model(path: str) -> Callable:
    """An ``error_model`` from a distilled surrogate folder (``distill.py``): the relative
    error at a pose is the surrogate's predicted position error of the estimate there
    (``sqrt(|mu_t|^2 + sum sigma_t^2)``, systematic and random) divided by
    ``(1 - p_invalid)(1 - p_fail)`` (a pose that often fails brings less)."""
    from squeeze_jax.distill import model as distill_model

    sur = distill_model.load(path)

    def scale(T_R_E, q, T_C_R):
        out = sur.predict(T_C_R @ T_R_E, q)
        mu_t = out["mu"][..., 3:]
        var_t = jnp.sum(jnp.exp(2.0 * out["log_sigma"][..., 3:]), -1)
        e = jnp.sqrt(jnp.sum(mu_t * mu_t, -1) + var_t)
        keep = (1.0 - out["p_invalid"]) * (1.0 - out["p_fail"])
        return e / jnp.maximum(keep, 1e-3)

    scale.folder = str(path)
    scale.uses_camera = True  # called as scale(T_R_E, q, T_C_R)
    return scale
