"""Rendered estimates inside ``jit``: the real image estimator in the training loop.

``estimators.make("rendered", image_estimator=NAME)`` (``NAME`` registered, never
imported: ``image_estimators``) gives an ``Estimator`` whose every
estimate renders the configuration with the paper's image noise (seeded by the key) and
runs the image estimator on the frame, through ``jax.pure_callback``: the environment,
``lax.scan`` and ``vmap`` (one frame after another) work unchanged. It is slow, a
rendered frame costs 50-150 ms on a CPU against microseconds for a jitted surrogate, so it
is for short runs that measure what distilling loses (``docs/distill.md``). Each process
builds its renderer and estimator once, on first use.

This module registers the name "rendered" in the estimator registry
(``estimators.registry``); its family is the image estimator's (``FAMILY_OF``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax import estimators
from squeeze_jax.estimators import registry as estimator_registry
from squeeze_jax.perception.image_estimators import FAMILY_OF, resolve

__all__ = ["RenderedParams", "build", "family_of", "make_estimator"]

_HOST: dict = {}


@dataclasses.dataclass(frozen=True)
class RenderedParams:
    image_estimator: str


def _executor():
    if "executor" not in _HOST:
        from concurrent.futures import ThreadPoolExecutor

        _HOST["executor"] = ThreadPoolExecutor(1, thread_name_prefix="squeeze-jax-render")
    return _HOST["executor"]


def _host_estimator(spec: str):
    if spec not in _HOST:
        from squeeze_jax.perception.image_estimators import RenderedEstimator
        from squeeze_jax.robot.scene import load_scene

        _HOST[spec] = RenderedEstimator(load_scene(), resolve(spec), strict=True)
    return _HOST[spec]


def make_estimator(image_estimator: str, seed: int = 0):
    """The ``Estimator`` that renders and runs ``image_estimator`` on every call; step sizes
    are its family's. ``image_estimator`` is a name registered in this process (the four
    built-ins, ``image_estimators.register_image_estimator``, or a ``module:function`` a
    command line imported with ``image_estimators.import_image_estimator``): it usually
    comes from a run's ``config.json``, so it is never imported here."""
    spec = str(image_estimator)
    resolve(spec)  # a bad or unregistered spec fails here, at the API boundary
    _, step_t, step_r = estimators.FAMILIES[FAMILY_OF.get(spec, "depth")]

    def render_and_estimate(key_data, q):
        est = _host_estimator(spec)
        _, d = est.estimate_one(key_data, q)
        T = np.asarray(d.T_C_E, np.float32)
        ok = bool(d.valid) and bool(np.all(np.isfinite(T)))
        return (T if ok else np.eye(4, dtype=np.float32)), np.bool_(ok)

    def host(key_data, q):
        # An OpenGL context is current in one thread; XLA runs callbacks on any of its
        # threads, so every render goes through the one thread that owns the context.
        args = (np.asarray(key_data), np.asarray(q, np.float64))
        return _executor().submit(render_and_estimate, *args).result()

    def measure(key, scene, q):
        return {"key": key}

    def solve(scene, q, m):
        shapes = (
            jax.ShapeDtypeStruct((4, 4), jnp.float32),
            jax.ShapeDtypeStruct((), jnp.bool_),
        )
        key_data = m["key"]
        if jax.dtypes.issubdtype(key_data.dtype, jax.dtypes.prng_key):
            key_data = jax.random.key_data(key_data)
        T, ok = jax.pure_callback(host, shapes, key_data, q, vmap_method="sequential")
        return T.astype(scene.q_low.dtype), ok

    return estimators.Estimator(
        "rendered", int(seed), RenderedParams(spec), float(step_t), float(step_r), measure, solve
    )


def build(seed: int, **params):
    """``estimators.make("rendered", seed, image_estimator=NAME)``: ``make_estimator`` of a
    registered ``NAME``; anything wrong with the parameters or the name is a
    ``ValueError``."""
    spec = params.pop("image_estimator", None)
    if spec is None or params:
        raise ValueError("params: make('rendered', image_estimator=NAME) (a registered name)")
    try:
        return make_estimator(spec, int(seed))
    except Exception as e:  # noqa: BLE001 - a bad spec is a bad argument
        raise ValueError(f"image_estimator: {str(e).removeprefix('image estimator: ')}") from e


def family_of(params: dict) -> str:
    """The family a rendered estimator follows: its image estimator's (``FAMILY_OF``,
    "depth" for a name not in it)."""
    return FAMILY_OF.get(params.get("image_estimator"), "depth")


estimator_registry.register("rendered", build, family_of)
