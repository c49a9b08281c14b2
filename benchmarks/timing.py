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


def time_pair_ms(first, second, repeats: int, reduce=statistics.median, warmup: int = 3) -> tuple[float, float]:
    """:func:`time_ms` of two functions with their calls interleaved (first, second, first, ...),
    so that a change of the machine's speed during the run (a shared host) affects both alike."""
    for _ in range(warmup):
        first()
        second()
    times: tuple[list, list] = ([], [])
    for _ in range(repeats):
        for fn, out in zip((first, second), times):
            start = time.perf_counter()
            fn()
            out.append(time.perf_counter() - start)
    return reduce(times[0]) * 1e3, reduce(times[1]) * 1e3


def preset_update(overrides, measure, epochs: int = 2):
    """The preset's environment, policy, replay buffer and ``SACUpdate``, built as ``train(cfg)``
    builds them (``build_training``; untrained networks), after ``epochs`` collection epochs
    into the buffer.

    ``measure()`` returns a tuple of counters (a clock, page faults); returns ``(update,
    buffer, deltas)`` with the counters' change over each collected epoch (the last is warm).
    """
    from msrs_torchrl.config import compose_config
    from msrs_torchrl.training import build_training, make_collector, tag_rows

    cfg = compose_config("config", [*overrides, "seed=0"])
    parts = build_training(cfg, capacity=epochs * cfg.collector.episodes_per_epoch * cfg.env.max_steps)
    collector = make_collector(cfg, parts.env, parts.policy, epochs=epochs)
    deltas, before = [], measure()
    for epoch, data in enumerate(collector):
        parts.buffer.extend(tag_rows(data, epoch).reshape(-1))
        after = measure()
        deltas.append(tuple(a - b for a, b in zip(after, before)))
        before = measure()
    collector.shutdown()
    return parts.update, parts.buffer, deltas


def update_steps(update, buffer, repeats: int, measure, warmup: int = 4) -> list[tuple]:
    """The counters' change over each of ``repeats`` gradient steps (sample + update, actor and
    critic steps alternating) after ``warmup`` steps."""
    for step in range(warmup):
        update(buffer.sample(), step)
    deltas = []
    for step in range(repeats):
        before = measure()
        update(buffer.sample(), step)
        deltas.append(tuple(a - b for a, b in zip(measure(), before)))
    return deltas
