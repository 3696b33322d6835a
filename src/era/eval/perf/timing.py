"""Wall-clock timing of repeated calls, summarised as mean and percentiles in milliseconds.

The one timer behind ``era latency`` (decisions) and ``era scale`` (retrieval): untimed warm-up calls
first, then each timed call on its own ``perf_counter`` interval.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np


def summary_ms(t_s: np.ndarray) -> dict[str, float]:
    """Mean / p50 / p95 / p99 in ms of times in seconds."""
    t = np.asarray(t_s) * 1e3
    return {"mean_ms": float(t.mean()), "p50_ms": float(np.percentile(t, 50)), "p95_ms": float(np.percentile(t, 95)),
            "p99_ms": float(np.percentile(t, 99))}


def call_times(fn: Callable[[int], Any], iters: int, warmup: int = 0,
               warm: Callable[[int], Any] | None = None) -> np.ndarray:
    """Seconds taken by each of ``fn(0) ... fn(iters - 1)``, after ``warmup`` untimed calls of
    ``warm`` (default ``fn``) on ``0 ... warmup - 1``."""
    warm = warm or fn
    for i in range(warmup):
        warm(i)
    t = np.empty(iters)
    for i in range(iters):
        tic = time.perf_counter()
        fn(i)
        t[i] = time.perf_counter() - tic
    return t


def timings(fn: Callable[[], Any], warmup: int, iters: int) -> dict[str, float]:
    """Mean / p50 / p95 / p99 wall time of ``fn()`` in ms, after ``warmup`` untimed calls."""
    return summary_ms(call_times(lambda _: fn(), iters, warmup))
