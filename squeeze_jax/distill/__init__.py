"""Distillation of image estimators into jitted surrogates (``distill.py``, docs/distill.md).

In the order the data flows:

* ``plan``: which poses are rendered (fit, held-out and move sets), from a seed.
* ``collect``: render each pose and run the image estimator on the frame (host code,
  resumable shards; an estimator that raises or returns garbage gives invalid samples).
* ``model``: the flax mixture-density model of the estimator's pose error, its fit, and
  surrogate folders on disk (``load``).
* ``surrogate``: the jitted ``estimate(key, scene, q)`` of a fitted model
  (``estimators.make("distilled", path=DIR)``; importing it registers the name
  "distilled").
* ``validate``: the surrogate against the real estimator on held-out poses and moves.
* ``along``: samples along an agent's own trajectories, for a DAgger-style refit.
* ``cell``: the cell a surrogate was distilled in (``distill.py --cell``: its record in
  ``config.json``, ``view_sha256``) and the refusal to use it in another.
* ``pipeline``: all of it for ``distill.py``.
"""

from squeeze_jax.distill import along, cell, collect, model, pipeline, plan, surrogate, validate
from squeeze_jax.distill.model import SurrogateError, load

__all__ = [
    "SurrogateError",
    "along",
    "cell",
    "collect",
    "load",
    "model",
    "pipeline",
    "plan",
    "surrogate",
    "validate",
]
