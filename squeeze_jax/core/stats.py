"""The paper's statistics (Tables I-IV): mean±std, median±MAD, IQR-mean±std, ADD AUC.

All functions are pure and jittable and reduce over the last axis, so a stack of result
vectors (..., N) gives (...,) statistics. Conventions (stated because papers differ):

- ``std`` is the population standard deviation (``ddof = 0``, numpy's default).
- ``mad`` is the raw median absolute deviation ``median(|x - median(x)|)``, unscaled
  (``scipy.stats.median_abs_deviation`` with its default ``scale=1.0``).
- ``iqr_mean`` / ``iqr_std`` are the mean and population std of the values between the
  first and third quartiles, both included (quartiles by linear interpolation, numpy's
  default ``np.percentile`` method). With two values none lies between the quartiles;
  then ``iqr_mean`` is the median and ``iqr_std`` 0.
- ``add_auc`` is the area under the ADD-threshold curve (fraction of ADD values at or
  below a threshold, for thresholds from 0 to ``max_threshold``) divided by
  ``max_threshold``, in percent (0-100), as in PoseCNN / the paper's Table II. It is
  computed exactly for the empirical curve: ``mean(max(0, 1 - ADD / max_threshold))``.

Non-finite values (an invalid estimate gives ``+inf`` error) count as the worst: a
``+inf`` raises the mean and the std to ``inf`` (and the IQR statistics when it lies in
the IQR) and counts as a miss in the AUC. NaN is not a result: eagerly, ``summary`` and
``add_auc`` raise a ``ValueError`` on NaN (and ``add_auc`` on a negative distance); inside
``jit``, ``summary`` of data with any NaN is NaN in every field and ``add_auc`` scores NaN
or negative values as misses, and ``with_valid=True`` returns the flag that says so.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.checks import check_finite, check_real, check_shape, concrete_numpy

__all__ = ["Summary", "summary", "add_auc", "add_threshold_curve", "spearman"]


class Summary(NamedTuple):
    mean: jnp.ndarray
    std: jnp.ndarray
    median: jnp.ndarray
    mad: jnp.ndarray
    iqr_mean: jnp.ndarray
    iqr_std: jnp.ndarray

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in self._asdict().items()}


def _order_stat(f, x):
    """``f`` (median / percentile) of ``x`` with ``+inf`` handled as the largest value.

    Interpolating between two ``+inf`` order statistics gives ``inf - inf = NaN``, so the
    infinities are replaced by a finite proxy far above any data and mapped back after.
    Finite data takes the plain path, bit for bit.
    """
    big = jnp.finfo(x.dtype).max / 8
    q = f(jnp.where(jnp.isposinf(x), big, x))
    return jnp.where(q >= big / 64, jnp.inf, q)


def summary_unchecked(x):
    bad = jnp.any(jnp.isnan(x) | jnp.isneginf(x), axis=-1)
    x = jnp.where(jnp.isnan(x) | jnp.isneginf(x), 0.0, x)
    mean = jnp.mean(x, axis=-1)
    is_inf = jnp.isinf(x)
    # inf - inf is NaN: a std over data with +inf is +inf (the worst), not NaN.
    std = jnp.where(jnp.any(is_inf, -1), jnp.inf, jnp.std(jnp.where(is_inf, 0.0, x), axis=-1))
    median = _order_stat(lambda v: jnp.median(v, axis=-1), x)
    m = median[..., None]
    dev_abs = jnp.where(x == m, 0.0, jnp.abs(x - m))
    mad = _order_stat(lambda v: jnp.median(v, axis=-1), dev_abs)
    q1, q3 = _order_stat(lambda v: jnp.percentile(v, jnp.array([25.0, 75.0]), axis=-1), x)
    inside = (x >= q1[..., None]) & (x <= q3[..., None])
    n_in = jnp.sum(inside, axis=-1)
    safe_n = jnp.maximum(n_in, 1)
    iqr_mean = jnp.sum(jnp.where(inside, x, 0.0), axis=-1) / safe_n
    inf_in = jnp.any(inside & is_inf, axis=-1)
    dev = jnp.where(inside & ~is_inf, x - iqr_mean[..., None], 0.0)
    iqr_std = jnp.where(inf_in, jnp.inf, jnp.sqrt(jnp.sum(dev**2, axis=-1) / safe_n))
    # Two values have no sample strictly between their quartiles: fall back to the median.
    iqr_mean = jnp.where(n_in > 0, iqr_mean, median)
    iqr_std = jnp.where(n_in > 0, iqr_std, 0.0)
    out = Summary(mean, std, median, mad, iqr_mean, iqr_std)
    # NaN (or -inf: not an error value) in, NaN out, in every field.
    return Summary(*(jnp.where(bad, jnp.nan, v) for v in out))


def summary(x, *, with_valid: bool = False):
    """Mean, std, median, MAD, IQR-mean and IQR-std of ``x`` (..., N) over the last axis.

    The paper reports errors as mean±std, median±MAD and IQR-mean±std (Tables I and IV);
    see the module docstring for the exact definitions and for non-finite values. ``N``
    must be >= 1. Eagerly, NaN or ``-inf`` raises a ``ValueError``; inside ``jit`` every field
    is NaN where the data has one, and ``with_valid=True`` returns ``(Summary, valid)``.
    """
    x = check_shape("x", x, (None,))
    if x.shape[-1] < 1:
        raise ValueError("x: need at least one value")
    a = concrete_numpy(x)
    if a is not None and np.any(np.isnan(a) | np.isneginf(a)):
        raise ValueError(
            f"x: contains {int((np.isnan(a) | np.isneginf(a)).sum())} NaN or -inf value(s) "
            "(an invalid result is +inf)"
        )
    x = jnp.asarray(x)
    out = summary_unchecked(x)
    valid = ~jnp.any(jnp.isnan(x) | jnp.isneginf(x), axis=-1)
    return (out, valid) if with_valid else out


def add_auc_unchecked(add, max_threshold):
    score = jnp.clip(1.0 - add / max_threshold, 0.0, 1.0)
    score = jnp.where(jnp.isnan(add) | (add < 0), 0.0, score)
    # float32 rounding of the mean can land a hair above 100: the AUC is a percentage.
    return jnp.clip(100.0 * jnp.mean(score, axis=-1), 0.0, 100.0)


def add_auc(add_values, max_threshold: float = 0.05, *, with_valid: bool = False):
    """Area under the ADD-threshold curve up to ``max_threshold`` (m), in percent (0-100).

    Paper Table II (AUC up to 5 cm). Exact for the empirical curve: a value ``d`` scores
    ``max(0, 1 - d / max_threshold)``; invalid (``+inf``) values score 0. ``add_values``
    (..., N), N >= 1, are distances: eagerly NaN or a negative value raises a
    ``ValueError``; inside ``jit`` they score 0 and ``with_valid=True`` returns
    ``(auc, valid)`` with ``valid`` False where the data held one. ``max_threshold`` is a
    positive finite number.
    """
    add_values = check_shape("add_values", add_values, (None,))
    if add_values.shape[-1] < 1:
        raise ValueError("add_values: need at least one value")
    max_threshold = check_real("max_threshold", max_threshold, positive=True)
    a = concrete_numpy(add_values)
    if a is not None:
        if np.any(np.isnan(a)):
            raise ValueError("add_values: contains NaN (an invalid estimate's ADD is +inf)")
        if np.any(a < 0):
            raise ValueError(f"add_values: distances must be >= 0, got min {a.min():g}")
    add_values = jnp.asarray(add_values)
    auc = add_auc_unchecked(add_values, max_threshold)
    valid = ~jnp.any(jnp.isnan(add_values) | (add_values < 0), axis=-1)
    return (auc, valid) if with_valid else auc


def add_threshold_curve(add_values, thresholds):
    """Fraction of ``add_values`` (..., N) at or below each threshold (T,): (..., T).

    The curve of the paper's Fig. 5; its normalised area is ``add_auc``.
    """
    add_values = check_shape("add_values", add_values, (None,))
    thresholds = check_shape("thresholds", thresholds, (None,))
    check_finite("thresholds", thresholds)
    thresholds = jnp.asarray(thresholds)
    return jnp.mean(add_values[..., None, :] <= thresholds[:, None], axis=-1)


def _rank(x) -> np.ndarray:
    x = np.asarray(x, np.float64)
    order = np.argsort(x, kind="mergesort")
    r = np.empty(len(x))
    r[order] = np.arange(len(x), dtype=np.float64)
    # Average ranks of ties.
    xs = x[order]
    start = 0
    for i in range(1, len(x) + 1):
        if i == len(x) or xs[i] != xs[start]:
            if i - start > 1:
                r[order[start:i]] = (start + i - 1) / 2
            start = i
    return r


def spearman(a, b) -> float:
    """Spearman's rank correlation (ties get average ranks); NaN for fewer than 3 pairs.

    Host code (numpy), not jittable: the validation of distilled surrogates and the
    rendered-versus-surrogate study use it on per-pose errors."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"spearman: two 1-D arrays of one length, got {a.shape} and {b.shape}")
    if len(a) < 3:
        return float("nan")
    ra, rb = _rank(a), _rank(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = np.sqrt((ra**2).sum() * (rb**2).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")
