"""A distilled surrogate as a jitted estimator: ``estimate(key, scene, q) -> (T_C_E_hat, valid)``.

``estimators.make("distilled", path=DIR)`` builds it from a ``distill.py`` folder. Per
configuration it computes the true ``T_C_E`` (forward kinematics), asks the error model
for the mixture at that pose, and draws: invalid with ``p_invalid``, else a gross failure
with ``p_fail`` (ξ from the failure Gaussian), else ξ from the systematic field plus the
residual noise; the estimate is ``T_C_E`` perturbed by ξ in the camera frame. The draws
come from ``key`` only, so the same key gives the same estimate bit for bit.

``noise`` and ``failures`` (both in [0, 1], default 1: the fitted estimator) scale the
residual σ and the failure and invalid probabilities. ``noise=0, failures=0`` is the
systematic field alone, every estimate ``T_C_E`` perturbed by ``μ(x)``: the mean of what the
estimator does at a pose, a reward without the draw-to-draw noise that a learner would
otherwise have to average out (``docs/distill.md``, "The systematic field as the training
signal").

The surrogate belongs to the cell it was distilled in (``distill.cell``): the first
concrete scene the estimator is called with (the environment's, eagerly or as a constant
inside ``jit``) must be that cell's, else it raises ``SurrogateError`` naming both.

This module registers the name "distilled" in the estimator registry
(``estimators.registry``); its family is the one recorded in the folder's ``config.json``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.distill import cell as D
from squeeze_jax.distill import model as M
from squeeze_jax.estimators import registry as estimator_registry
from squeeze_jax.robot import kinematics

__all__ = ["DistilledParams", "build", "family_of", "make_estimator", "sample_error"]


@dataclasses.dataclass(frozen=True)
class DistilledParams:
    path: str
    spec: str  # the image estimator it was distilled from
    family: str  # whose action steps it takes
    noise: float = 1.0  # scale of the residual σ
    failures: float = 1.0  # scale of p_fail and p_invalid


def sample_error(sur: M.Surrogate, key, T_C_E, q, noise=1.0, failures=1.0):
    """One draw of (ξ (6,), valid ()) for one configuration; ``noise`` scales the residual
    (and the failure's) σ, ``failures`` the failure and invalid probabilities."""
    out = sur.predict(T_C_E, q)
    k1, k2, k3 = jax.random.split(key, 3)
    fail = jax.random.uniform(k1) < failures * out["p_fail"]
    invalid = jax.random.uniform(k2) < failures * out["p_invalid"]
    mu = jnp.where(fail, out["mu_f"], out["mu"])
    ls = jnp.where(fail, out["log_sigma_f"], out["log_sigma"])
    xi = mu + noise * jnp.exp(ls) * jax.random.normal(k3, (6,), mu.dtype)
    return xi, ~invalid


def make_estimator(path, seed: int = 0, noise: float = 1.0, failures: float = 1.0):
    """The ``Estimator`` of the surrogate in folder ``path`` (``SurrogateError`` if it is
    missing or corrupt). ``seed`` is kept for the common signature; a distilled surrogate
    has one error field, its estimator's. ``noise``, ``failures``: see the module."""
    from squeeze_jax.estimators import Estimator, se3_perturb

    for name, v in (("noise", noise), ("failures", failures)):
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0.0 <= float(v) <= 1.0):
            raise ValueError(f"{name}: a scale in [0, 1], got {v!r}")
    noise, failures = float(noise), float(failures)
    sur = M.load(path)
    cfg = sur.config
    checked: list = []  # the scenes found to be the surrogate's cell (held: ids stay unique)

    def check(scene):
        """Refuse a scene of another cell, once per concrete scene (a traced one, a
        ``jit`` argument, cannot be hashed and is let through)."""
        if any(s is scene for s in checked):
            return
        arrays = (scene.T_C_R, scene.K, scene.T_parent, scene.T_6_M, scene.T_6_E)
        if any(isinstance(a, jax.core.Tracer) for a in arrays):
            return
        D.check_scene(cfg, scene, where=str(path))
        checked[:] = checked[-7:] + [scene]

    def measure(key, scene, q):
        return {"key": key}

    def solve(scene, q, m):
        check(scene)
        T_C_E = scene.T_C_R @ kinematics.fk_unchecked(scene, q)
        xi, valid = sample_error(sur, m["key"], T_C_E, q, noise, failures)
        xi = xi.astype(T_C_E.dtype)
        return se3_perturb(T_C_E, xi[:3], xi[3:]), valid

    p = DistilledParams(
        str(path), str(cfg.get("spec", "")), str(cfg.get("family", "depth")), noise, failures
    )
    est = Estimator(
        "distilled", int(seed), p, float(cfg["step_t"]), float(cfg["step_r"]), measure, solve
    )
    return est


def build(seed: int, **params):
    """``estimators.make("distilled", seed, path=DIR, ...)``: the surrogate in ``DIR``
    (``make_estimator``) with its ``noise`` and ``failures`` scales, and ``step_t`` /
    ``step_r`` (> 0) replacing the action steps of its config."""
    path = params.pop("path", None)
    if path is None:
        raise ValueError("path: make('distilled', path=DIR) needs a folder written by distill.py")
    steps = {k: params.pop(k) for k in ("step_t", "step_r") if k in params}
    scales = {k: params.pop(k) for k in ("noise", "failures") if k in params}
    if params:
        raise ValueError(
            "params: distilled takes path, step_t, step_r, noise and failures, "
            f"not {sorted(params)}"
        )
    est = make_estimator(path, seed, **scales)
    for k, v in steps.items():
        if not (np.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"params: {k} must be > 0, got {v}")
    return dataclasses.replace(est, **{k: float(v) for k, v in steps.items()})


def family_of(params: dict) -> str:
    """The family a distilled surrogate follows: ``config.json``'s ``family`` of the folder
    ``params["path"]`` ("depth" if it names none)."""
    return str(M.load(params["path"]).config.get("family", "depth"))


estimator_registry.register("distilled", build, family_of)
