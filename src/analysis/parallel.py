"""The analysis' one way to use the CPUs: a map over forked worker processes."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from typing import TypeVar

T, R = TypeVar("T"), TypeVar("R")


def parallel_map(function: Callable[[T], R], items: list[T], per_worker: int = 8) -> list[R]:
    """``[function(item) for item in items]``, in forked worker processes, one per CPU, where there are at least
    ``per_worker`` items per worker (a sweep's report, after its training, has the CPUs to itself)."""
    workers = min(len(os.sched_getaffinity(0)), len(items) // per_worker)
    if workers < 2:
        return [function(item) for item in items]
    with multiprocessing.get_context("fork").Pool(workers) as pool:
        found = pool.map(function, items, chunksize=max(1, len(items) // (4 * workers)))
        pool.close()  # the workers exit on their own: the pool's exit would terminate them, and a worker forked
        pool.join()  # from a sweep has its SIGTERM handler (src.sweep), which prints a KeyboardInterrupt each
    return found
