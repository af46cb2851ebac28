"""Shared helpers of the benchmark scripts (timing: the median of repeats of batched calls, single-threaded torch)."""

import os
import platform
import statistics
import time
from collections.abc import Callable

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import torch as th

th.set_num_threads(1)


def bench(
    fn: Callable[[], object],
    target_s: float = 0.02,
    repeats: int = 9,
    warmup_s: float = 0.05,
    clock: Callable[[], float] = time.perf_counter,
) -> float:
    """
    Median seconds per call of ``fn``: called ``n`` times per repeat, ``n`` chosen so that a repeat takes about
    ``target_s``, after ``warmup_s`` of warm-up. ``clock=time.thread_time`` counts this thread's CPU time only (on a
    shared machine, wall time also counts the time other processes hold the core).
    """
    t_end = clock() + warmup_s
    while True:
        fn()
        if clock() >= t_end:
            break
    t0 = clock()
    fn()
    one = max(clock() - t0, 1e-7)
    n = int(min(100_000, max(1, target_s / one)))
    results = []
    for _ in range(repeats):
        t0 = clock()
        for _ in range(n):
            fn()
        results.append((clock() - t0) / n)
    return statistics.median(results)


def machine() -> str:
    """One line describing the machine and library versions."""
    import numpy as np
    import stable_baselines3

    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
        f"torch {th.__version__} ({th.get_num_threads()} thread), numpy {np.__version__}, SB3 {stable_baselines3.__version__}"
    )
