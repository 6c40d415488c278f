"""The estimator protocol: the ``Estimator`` dataclass and the shared builder of a family.

An estimator is a pure, jittable ``estimate(key, scene, q) -> (T_C_E_hat, valid)`` made of
a ``measure`` (the simulated measurement: pixels, depth points, ...) and a ``solve`` (the
real solver run on it). ``make_family`` checks a family's parameters and step sizes and
builds its ``Estimator``; each family module (``keypoint``, ``depth``, ``zero_shot``,
``marker``) registers a builder that calls it (``estimators.registry``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.checks import finite_p
from squeeze_jax.robot import kinematics
from squeeze_jax.robot.scene import Scene

__all__ = ["DEG", "Estimator", "make_family"]

DEG = np.pi / 180.0


@dataclasses.dataclass(frozen=True, eq=False)
class Estimator:
    """A pose estimator: call it as ``estimate(key, scene, q) -> (T_C_E_hat, valid)``.

    ``q`` (..., n) for the scene's n joints; outputs (..., 4, 4) and (...,). ``step_t`` /
    ``step_r`` are the family's action step sizes in the paper (metres, radians), used by
    the environment.
    """

    name: str
    seed: int
    params: Any
    step_t: float
    step_r: float
    measure: Callable = dataclasses.field(repr=False)  # (key, scene, q) -> measurement
    solve: Callable = dataclasses.field(repr=False)  # (scene, q, measurement) -> (T, valid)

    def single(self, key, scene: Scene, q):
        """Unbatched estimate for one configuration (n,), for use inside jit (the env's).

        ``valid`` is the family's own test (PnP converged, enough points, marker seen...)
        AND the joints are finite and inside their limits AND the estimate is finite.
        Joints that are not valid are measured at home (so no NaN enters the solvers) and
        give the identity; so does a non-finite estimate. Where only the family's test
        fails, the estimate is the solver's own (finite) output, flagged invalid.
        """
        q = jnp.asarray(q, scene.q_low.dtype)
        q_ok = kinematics.within_limits(scene, q)
        q = jnp.where(q_ok, q, scene.q_home)
        T, valid = self.solve(scene, q, self.measure(key, scene, q))
        T = T.astype(scene.q_low.dtype)
        keep = q_ok & finite_p(T, 2)
        return jnp.where(keep, T, jnp.eye(4, dtype=T.dtype)), valid & keep

    def __call__(self, key, scene: Scene, q):
        """Estimates ``(T_C_E_hat (..., 4, 4), valid (...,))`` for joints ``q`` (..., n).

        Eagerly, non-finite or out-of-limit ``q`` raises a ``ValueError``; under ``jit``
        they give ``valid = False`` and the identity (see ``single``).
        """
        q = kinematics.check_q(scene, q)
        batch = q.shape[:-1]
        n = int(np.prod(batch, dtype=int))
        keys = jax.random.split(key, max(n, 1))[:n]
        flat = q.reshape(-1, scene.n_joints)
        T, valid = jax.vmap(lambda k, qq: self.single(k, scene, qq))(keys, flat)
        return T.reshape(batch + (4, 4)), valid.reshape(batch)

    def measurements(self, key, scene: Scene, q):
        """The simulated measurements (pixels, depth points, ...) for ``q`` (..., n), with
        the same keys as ``__call__``: feed them to another solver to compare."""
        q = kinematics.check_q(scene, q)
        batch = q.shape[:-1]
        n = int(np.prod(batch, dtype=int))
        keys = jax.random.split(key, max(n, 1))[:n]
        m = jax.vmap(lambda k, qq: self.measure(k, scene, qq))(keys, q.reshape(-1, scene.n_joints))
        return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), m)


def make_family(
    name: str,
    cls: type,
    step_t: float,
    step_r: float,
    measure_solve: Callable,
    seed: int,
    params: dict,
) -> Estimator:
    """The ``Estimator`` of family ``name``: ``params`` override the fields of its
    parameter class ``cls`` (``step_t`` / ``step_r`` the default action step sizes), are
    checked (known, finite, >= 0; a ``ValueError`` naming the field otherwise), and
    ``measure_solve(seed, p) -> (measure, solve)`` builds its two functions."""
    step_t = float(params.pop("step_t", step_t))
    step_r = float(params.pop("step_r", step_r))
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - fields)
    if unknown:
        raise ValueError(f"params: {name} has no parameter(s) {unknown}; known: {sorted(fields)}")
    p = cls(**params)
    for f in dataclasses.fields(p):
        v = getattr(p, f.name)
        if v is None and f.name == "side_m":  # the scene's marker side
            continue
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"params: {f.name} must be finite and >= 0, got {v}")
    if step_t <= 0 or step_r <= 0:
        raise ValueError("params: step_t and step_r must be > 0")
    measure, solve = measure_solve(int(seed), p)
    return Estimator(name, int(seed), p, step_t, step_r, measure, solve)
