"""The analysis' one way to use the CPUs: a map over forked worker processes, which die with the process that
forked them."""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

T, R = TypeVar("T"), TypeVar("R")
PR_SET_PDEATHSIG = 1  # prctl(2)


def die_with_the_parent() -> None:
    """Linux: the kernel SIGKILLs this process when its parent dies (a SIGKILL leaves the parent no time to stop
    its workers, which would otherwise run on, or wait for work for good)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _worker_starts() -> None:
    """A pool worker: it dies with its parent, and a SIGTERM (the pool's, once another worker died) ends it, whatever
    handler it inherited from the sweep (src.sweep turns SIGTERM into KeyboardInterrupt, which a worker waiting on
    the pool's lock would never see, leaving the pool's shutdown waiting for it for good)."""
    die_with_the_parent()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


_TASK: Callable | None = None  # the running map's function: its forked workers inherit it, unpickled


def _call_task(item: T) -> R:
    assert _TASK is not None
    return _TASK(item)


def parallel_map(function: Callable[[T], R], items: list[T], per_worker: int = 8) -> list[R]:
    """``[function(item) for item in items]``, in forked worker processes, one per CPU, where there are at least
    ``per_worker`` items per worker (a sweep's report, after its training, has the CPUs to itself). The workers
    inherit ``function`` (and what it binds, such as a 1,000-seed panel) through the fork, so only the items and
    results are pickled. A worker that dies (the OOM killer) raises ``BrokenProcessPool`` here, where
    ``multiprocessing.Pool`` would wait for good."""
    global _TASK
    workers = min(len(os.sched_getaffinity(0)), len(items) // per_worker)
    if workers < 2:
        return [function(item) for item in items]
    fork = multiprocessing.get_context("fork")
    outer, _TASK = _TASK, function
    try:
        with ProcessPoolExecutor(workers, mp_context=fork, initializer=_worker_starts) as pool:
            # its exit waits for the workers to exit on their own (terminating them would print the
            # KeyboardInterrupt of the SIGTERM handler that a worker forked from a sweep has, src.sweep)
            return list(pool.map(_call_task, items, chunksize=max(1, len(items) // (4 * workers))))
    finally:
        _TASK = outer
