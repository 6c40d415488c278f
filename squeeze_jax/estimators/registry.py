"""The estimator registry: every name ``make`` takes, registered where it is defined.

The four jitted families register in ``estimators`` ("keypoint", "depth", "zero_shot",
"marker"), the distilled surrogate in ``distill`` ("distilled") and the real image
estimator on rendered images in ``perception`` ("rendered"). ``import squeeze_jax``
imports every layer, so each built-in name is known once the package is imported; this
module never imports the layers above it to resolve a name.

A builder is ``build(seed: int, **params) -> Estimator``. ``family`` is the family whose
physics and step sizes the estimator follows: a name, or a function of the ``params``
(a distilled surrogate follows the family recorded in its folder).

Example::

    import squeeze_jax as sj
    from squeeze_jax.estimators import registry
    registry.names()   # ('keypoint', 'depth', 'zero_shot', 'marker', 'rendered', 'distilled')
    est = registry.make("marker", seed=0)
    registry.family_of("marker")   # 'marker'
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from squeeze_jax.core.registry import Registry

__all__ = ["register", "make", "names", "family_of"]

_ESTIMATORS = Registry("estimator")


def register(name: str, build: Callable, family: str | Callable[[dict], str] | None = None):
    """Register ``build(seed, **params) -> Estimator`` under ``name``; ``family`` is a
    family name or ``family(params) -> str``."""
    _ESTIMATORS.register(name, build, family)


def names() -> tuple[str, ...]:
    """Every registered estimator name, in registration order."""
    return _ESTIMATORS.names()


def family_of(name, params=()) -> str | None:
    """The family whose physics and step sizes ``name`` follows (``None`` for a name that
    is not registered, such as a user's function)."""
    if name not in _ESTIMATORS:
        return None
    family = _ESTIMATORS.family(name)
    return family(dict(params)) if callable(family) else family


def make(name: str, seed: int = 0, **params):
    """Build the estimator registered as ``name`` with network instance ``seed`` and the
    builder's ``params``. An unknown name (the message lists the registered ones) or a bad
    seed raises ``ValueError``.

    The built-in names: a family ("keypoint", "depth", "zero_shot", "marker"), whose
    ``params`` override its physics parameters (``KeypointParams`` etc.) and ``step_t`` /
    ``step_r`` the action step sizes; ``make("distilled", path=DIR)``, a distilled surrogate
    of an image estimator with ``DIR`` written by ``distill.py`` (``squeeze_jax.distill``;
    its ``noise`` and ``failures`` in [0, 1], default 1, scale the residual noise and the
    failure and invalid probabilities); ``make("rendered", image_estimator=NAME)``, a real
    image estimator on rendered images, ``NAME`` registered in this process
    (``perception.image_estimators``: a name from a file never imports code).
    """
    if name not in _ESTIMATORS:
        raise ValueError(f"name: unknown estimator {name!r}; choose from {sorted(names())}")
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed: must be a non-negative integer, got {seed!r}")
    return _ESTIMATORS.make(name, int(seed), **params)
