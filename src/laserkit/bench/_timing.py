"""Timing helpers shared by the benchmarks: CPU-time medians on one pinned core."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

__all__ = ["cpu_median", "one_core"]


def cpu_median(fn: Callable[[], object], repeats: int, inner: int = 1, warmup: int = 1) -> float:
    """Median CPU time of ``fn`` (seconds per call) over ``repeats`` timings of ``inner`` calls.

    CPU time (``time.process_time``) of the process, not wall time: on a shared machine the
    wall clock moves with other jobs' load."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.process_time()
        for _ in range(inner):
            fn()
        ts.append((time.process_time() - t0) / inner)
    return float(np.median(ts))


@contextmanager
def one_core() -> Iterator[None]:
    """Pin the process to one CPU, OpenCV to one thread and numpy's BLAS to one thread,
    restoring all three afterwards. (BLAS threads left running on the one pinned core spin
    against each other: a 5 Mpx render measured 2.5x slower.)"""
    import cv2
    from threadpoolctl import threadpool_limits

    threads = cv2.getNumThreads()
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    cv2.setNumThreads(1)
    if affinity:
        os.sched_setaffinity(0, {min(affinity)})
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        cv2.setNumThreads(threads)
        if affinity:
            os.sched_setaffinity(0, affinity)
