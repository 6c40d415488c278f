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

Non-finite values (an invalid estimate gives ``+inf`` error) count as the worst: they
raise the mean to ``inf`` and count as misses in the AUC; ``summary`` of data with any
NaN is NaN in every field.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from squeeze_jax._checks import check_shape

__all__ = ["Summary", "summary", "add_auc", "add_threshold_curve"]


class Summary(NamedTuple):
    mean: jnp.ndarray
    std: jnp.ndarray
    median: jnp.ndarray
    mad: jnp.ndarray
    iqr_mean: jnp.ndarray
    iqr_std: jnp.ndarray

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in self._asdict().items()}


def _summary(x):
    mean = jnp.mean(x, axis=-1)
    std = jnp.std(x, axis=-1)
    median = jnp.median(x, axis=-1)
    mad = jnp.median(jnp.abs(x - median[..., None]), axis=-1)
    q1, q3 = jnp.percentile(x, jnp.array([25.0, 75.0]), axis=-1)
    inside = (x >= q1[..., None]) & (x <= q3[..., None])
    n_in = jnp.sum(inside, axis=-1)
    safe_n = jnp.maximum(n_in, 1)
    iqr_mean = jnp.sum(jnp.where(inside, x, 0.0), axis=-1) / safe_n
    dev = jnp.where(inside, x - iqr_mean[..., None], 0.0)
    iqr_std = jnp.sqrt(jnp.sum(dev**2, axis=-1) / safe_n)
    # Two values have no sample strictly between their quartiles: fall back to the median.
    iqr_mean = jnp.where(n_in > 0, iqr_mean, median)
    iqr_std = jnp.where(n_in > 0, iqr_std, 0.0)
    return Summary(mean, std, median, mad, iqr_mean, iqr_std)


def summary(x) -> Summary:
    """Mean, std, median, MAD, IQR-mean and IQR-std of ``x`` (..., N) over the last axis.

    The paper reports errors as mean±std, median±MAD and IQR-mean±std (Tables I and IV);
    see the module docstring for the exact definitions.
    """
    x = check_shape("x", x, (None,))
    if x.shape[-1] < 1:
        raise ValueError("x: need at least one value")
    return _summary(x)


def _add_auc(add, max_threshold):
    score = jnp.clip(1.0 - add / max_threshold, 0.0, 1.0)
    score = jnp.where(jnp.isnan(add), 0.0, score)
    return 100.0 * jnp.mean(score, axis=-1)


def add_auc(add_values, max_threshold: float = 0.05):
    """Area under the ADD-threshold curve up to ``max_threshold`` (m), in percent (0-100).

    Paper Table II (AUC up to 5 cm). Exact for the empirical curve: a value ``d`` scores
    ``max(0, 1 - d / max_threshold)``; invalid (``inf`` or NaN) values score 0.
    """
    add_values = check_shape("add_values", add_values, (None,))
    if not max_threshold > 0:
        raise ValueError(f"max_threshold: must be > 0, got {max_threshold}")
    return _add_auc(add_values, max_threshold)


def add_threshold_curve(add_values, thresholds):
    """Fraction of ``add_values`` (..., N) at or below each threshold (T,): (..., T).

    The curve of the paper's Fig. 5; its normalised area is ``add_auc``.
    """
    add_values = check_shape("add_values", add_values, (None,))
    thresholds = jnp.asarray(thresholds)
    return jnp.mean(add_values[..., None, :] <= thresholds[:, None], axis=-1)
