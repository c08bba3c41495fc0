"""Shared timing helper of the benchmark scripts (run them as ``python benchmarks/NAME.py``)."""

import time


def best_seconds(fn, repeats: int = 5) -> float:
    """Best wall time of ``repeats`` calls after one warm-up call (worker start, caches, JIT)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)
