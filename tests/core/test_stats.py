"""sj.summary and sj.add_auc against numpy / scipy references and hand-computed values."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

import squeeze_jax as sj

MODES = {"eager": lambda f: f, "jit": jax.jit}


def _reference_summary(x):
    q1, q3 = np.percentile(x, [25, 75])
    inner = x[(x >= q1) & (x <= q3)]
    if inner.size == 0:  # two values: the documented fallback
        inner = np.array([np.median(x)])
    return {
        "mean": np.mean(x),
        "std": np.std(x),
        "median": np.median(x),
        "mad": sps.median_abs_deviation(x),
        "iqr_mean": np.mean(inner),
        "iqr_std": np.std(inner),
    }


@pytest.mark.parametrize("mode", MODES)
def test_summary_hand_computed(mode):
    s = MODES[mode](sj.summary)(jnp.array([1.0, 2.0, 3.0, 4.0, 100.0]))
    # quartiles 2 and 4 -> inner values 2, 3, 4; median 3; |x - 3| = 2,1,0,1,97 -> MAD 1
    np.testing.assert_allclose(s.mean, 22.0, rtol=1e-6)
    np.testing.assert_allclose(s.median, 3.0)
    np.testing.assert_allclose(s.mad, 1.0)
    np.testing.assert_allclose(s.iqr_mean, 3.0)
    np.testing.assert_allclose(s.iqr_std, np.sqrt(2.0 / 3.0), rtol=1e-6)
    np.testing.assert_allclose(s.std, np.std([1, 2, 3, 4, 100.0]), rtol=1e-6)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("n", [1, 2, 7, 100, 1001])
def test_summary_matches_numpy_scipy_on_heavy_tailed_samples(mode, n):
    rng = np.random.default_rng(n)
    x = np.abs(rng.standard_t(df=2, size=n))  # errors: positive, heavy tailed
    s = MODES[mode](sj.summary)(jnp.asarray(x, jnp.float32))
    ref = _reference_summary(x)
    chex.assert_tree_all_finite(s)
    for k, v in ref.items():
        np.testing.assert_allclose(float(getattr(s, k)), v, rtol=2e-5, atol=1e-6, err_msg=k)


def test_summary_batched_over_leading_axes():
    rng = np.random.default_rng(3)
    x = rng.gamma(2.0, size=(3, 4, 50))
    s = sj.summary(jnp.asarray(x, jnp.float32))
    chex.assert_shape(list(s), (3, 4))
    np.testing.assert_allclose(s.mad, sps.median_abs_deviation(x, axis=-1), rtol=1e-5)


def test_summary_inf_is_worst_not_nan_and_bad_input_raises():
    s = sj.summary(jnp.array([1.0, 2.0, 3.0, jnp.inf]))
    assert np.isinf(float(s.mean))
    np.testing.assert_allclose(float(s.median), 2.5)
    with pytest.raises(ValueError, match="at least one"):
        sj.summary(jnp.zeros((0,)))
    with pytest.raises(ValueError, match="x: expected shape"):
        sj.summary(jnp.float32(1.0))


@pytest.mark.parametrize("mode", MODES)
def test_add_auc_hand_computed(mode):
    f = MODES[mode](sj.add_auc)
    # 0 -> 1, 2.5 cm -> 0.5, 5 cm -> 0, 10 cm -> 0: mean 0.375
    np.testing.assert_allclose(f(jnp.array([0.0, 0.025, 0.05, 0.10])), 37.5, rtol=1e-6)
    # +inf (an invalid estimate) scores 0; NaN is refused eagerly and scores 0 under jit.
    np.testing.assert_allclose(f(jnp.array([0.01, jnp.inf, 0.2])), 80.0 / 3, rtol=1e-6)
    if mode == "eager":
        with pytest.raises(ValueError, match="add_values"):
            f(jnp.array([0.01, jnp.inf, jnp.nan]))
    else:
        np.testing.assert_allclose(f(jnp.array([0.01, jnp.inf, jnp.nan])), 80.0 / 3, rtol=1e-6)


@pytest.mark.parametrize("mode", MODES)
def test_add_auc_equals_numerical_integral_of_the_threshold_curve(mode):
    rng = np.random.default_rng(0)
    add = rng.lognormal(np.log(0.01), 1.0, size=500)  # ~1 cm, some beyond 5 cm
    thresholds = np.linspace(0.0, 0.05, 200_001)
    curve = (add[None, :] <= thresholds[:, None]).mean(1)
    ref = 100.0 * np.trapezoid(curve, thresholds) / 0.05
    got = float(MODES[mode](sj.add_auc)(jnp.asarray(add)))
    np.testing.assert_allclose(got, ref, atol=2e-3)
    ours = sj.stats.add_threshold_curve(jnp.asarray(add), jnp.asarray(thresholds[::1000]))
    np.testing.assert_allclose(ours, curve[::1000], atol=1e-6)


def test_add_auc_rejects_bad_threshold():
    with pytest.raises(ValueError, match="max_threshold"):
        sj.add_auc(jnp.ones(3), max_threshold=0.0)


def test_summary_traces_once_for_a_shape():
    f = chex.assert_max_traces(sj.stats.summary_unchecked, n=1)
    g = jax.jit(f)
    for seed in range(3):
        g(jax.random.uniform(jax.random.PRNGKey(seed), (20,)))
