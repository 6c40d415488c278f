"""Wall-clock timing for the benchmarks."""

from __future__ import annotations

import time

import jax
import numpy as np


def median_seconds(fn, reps: int = 20, budget_s: float = 5.0) -> float:
    """Median seconds per call of ``fn()`` (its result blocked on) over up to ``reps``
    calls within ``budget_s``."""
    ts, start = [], time.perf_counter()
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
        if time.perf_counter() - start > budget_s:
            break
    return float(np.median(ts))
