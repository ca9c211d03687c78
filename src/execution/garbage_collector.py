"""Python's cyclic garbage collector around a sweep's long-lived objects.

A sweep keeps each job's composed config (about a thousand OmegaConf nodes, all in reference cycles) until its
batch ends. The collector's full pass traverses every tracked object and starts whenever a quarter more objects
have survived since the last one, so composing 7,600 jobs (7 million objects) cost 15 s of full passes that
collected nothing, the report's first full pass 6 s, and the interpreter's last pass at exit 14 s. Objects set
aside (``gc.freeze``) are left out of the passes until they are given back (``gc.unfreeze``).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


def set_aside() -> None:
    """Collect the young generations' garbage, then leave every object alive now out of the collector's passes
    until ``give_back``."""
    gc.collect(1)
    gc.freeze()


def give_back() -> None:
    """Every object set aside is the collector's again (the next full pass traverses it)."""
    gc.unfreeze()


@contextmanager
def objects_set_aside() -> Iterator[None]:
    """The objects alive on entry are left out of the collector's passes inside the block."""
    set_aside()
    try:
        yield
    finally:
        give_back()


def skip_last_pass() -> None:
    """At the end of a command: the interpreter's last full pass would traverse (and free one by one) what the
    command kept; the OS frees a process's memory at once. Resources are not left to it: the runs' store is
    closed at exit (``src.tracking.sqlstore.use_wal``)."""
    gc.freeze()
