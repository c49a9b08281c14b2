"""Timing helper shared by the benchmark scripts (run as ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import statistics
import time


def time_ms(fn, repeats: int, reduce=statistics.median, warmup: int = 3) -> float:
    """``reduce`` (median by default) of ``repeats`` timed calls of ``fn`` after ``warmup``, in ms."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return reduce(times) * 1e3
