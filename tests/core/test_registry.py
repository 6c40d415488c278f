"""squeeze_jax.core.registry and the estimator registry built on it."""

from __future__ import annotations

import pytest

import squeeze_jax as sj
from squeeze_jax.core.registry import Registry
from squeeze_jax.estimators import registry as estimators


def test_register_make_names_family():
    r = Registry("shape")
    square = lambda side=1.0: side * side  # noqa: E731
    r.register("square", square, family="polygon")
    r.register("square", square, family="polygon")  # the same builder again: a no-op
    assert r.make("square", side=3.0) == 9.0 and r.names() == ("square",)
    assert r.family("square") == "polygon" and "square" in r and 3 not in r
    with pytest.raises(ValueError, match="shape 'square' is already registered"):
        r.register("square", lambda: 0)
    with pytest.raises(ValueError, match=r"unknown shape 'circle'; choose from \['square'\]"):
        r.make("circle")
    for bad in ("", " square", None):
        with pytest.raises(ValueError, match="name"):
            r.register(bad, square)
    with pytest.raises(ValueError, match="build: a callable"):
        r.register("cube", 3)


def test_every_built_in_estimator_is_registered_where_it_is_defined():
    assert set(estimators.names()) >= {
        "keypoint", "depth", "zero_shot", "marker", "distilled", "rendered",
    }  # fmt: skip
    assert sj.estimators.make("marker", seed=0).name == "marker"
    assert estimators.family_of("keypoint") == "keypoint"
    assert estimators.family_of("rendered", {"image_estimator": "keypoint_cnn"}) == "keypoint"
    assert estimators.family_of("not registered") is None
    with pytest.raises(ValueError, match="unknown estimator 'nope'"):
        estimators.make("nope")
    with pytest.raises(ValueError, match="seed: must be a non-negative integer"):
        estimators.make("marker", seed=-1)
