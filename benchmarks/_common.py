"""Helpers shared by the benchmarks: medians of repeated timings, a JSON result line."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from typing import Any


def median_time(
    fn: Callable[[], Any], repeat: int = 5, warmup: int = 1, clock: Callable[[], float] = time.perf_counter
) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def interleaved_medians(fns: dict[str, Callable[[], Any]], repeat: int = 5) -> dict[str, float]:
    """Median time of each function, run in turns (a, b, a, b, ...) so drift hits all alike."""
    for fn in fns.values():
        fn()  # warm up
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def report(name: str, figures: dict[str, Any]) -> None:
    for k, v in figures.items():
        print(f"{k:40s} {v:.4g}" if isinstance(v, float) else f"{k:40s} {v}")
    print(json.dumps({"benchmark": name, **figures}))
