"""A distilled surrogate as a jitted estimator: ``estimate(key, scene, q) -> (T_C_E_hat, valid)``.

``estimators.make("distilled", path=DIR)`` builds it from a ``distill.py`` folder. Per
configuration it computes the true ``T_C_E`` (forward kinematics), asks the error model
for the mixture at that pose, and draws: invalid with ``p_invalid``, else a gross failure
with ``p_fail`` (ξ from the failure Gaussian), else ξ from the systematic field plus the
residual noise; the estimate is ``T_C_E`` perturbed by ξ in the camera frame. The draws
come from ``key`` only, so the same key gives the same estimate bit for bit.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from squeeze_jax import kinematics
from squeeze_jax.distill import model as M

__all__ = ["DistilledParams", "make_estimator", "sample_error"]


@dataclasses.dataclass(frozen=True)
class DistilledParams:
    path: str
    spec: str  # the image estimator it was distilled from
    family: str  # whose action steps it takes


def sample_error(sur: M.Surrogate, key, T_C_E, q):
    """One draw of (ξ (6,), valid ()) for one configuration."""
    out = sur.predict(T_C_E, q)
    k1, k2, k3 = jax.random.split(key, 3)
    fail = jax.random.uniform(k1) < out["p_fail"]
    invalid = jax.random.uniform(k2) < out["p_invalid"]
    mu = jnp.where(fail, out["mu_f"], out["mu"])
    ls = jnp.where(fail, out["log_sigma_f"], out["log_sigma"])
    xi = mu + jnp.exp(ls) * jax.random.normal(k3, (6,), mu.dtype)
    return xi, ~invalid


def make_estimator(path, seed: int = 0):
    """The ``Estimator`` of the surrogate in folder ``path`` (``SurrogateError`` if it is
    missing or corrupt). ``seed`` is kept for the common signature; a distilled surrogate
    has one error field, its estimator's."""
    from squeeze_jax.estimators import Estimator, _se3_perturb

    sur = M.load(path)
    cfg = sur.config

    def measure(key, scene, q):
        return {"key": key}

    def solve(scene, q, m):
        T_C_E = scene.T_C_R @ kinematics._fk(scene, q)
        xi, valid = sample_error(sur, m["key"], T_C_E, q)
        xi = xi.astype(T_C_E.dtype)
        return _se3_perturb(T_C_E, xi[:3], xi[3:]), valid

    p = DistilledParams(str(path), str(cfg.get("spec", "")), str(cfg.get("family", "depth")))
    est = Estimator(
        "distilled", int(seed), p, float(cfg["step_t"]), float(cfg["step_r"]), measure, solve
    )
    return est
