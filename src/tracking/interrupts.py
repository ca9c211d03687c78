"""Store calls that Ctrl-C and SIGTERM do not cut in half."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def interrupts_held() -> Iterator[None]:
    """Ctrl-C and SIGTERM wait until the block has run: an interrupt inside a store transaction would leave
    it open, holding the write lock that the cleanup then waits for, or lose track of a run it created.

    Python runs signal handlers in the main thread, whichever thread the kernel hands the signal to, so
    masking the signal in this thread (``pthread_sigmask``) holds nothing while another thread (MLflow
    starts some) can take it. The handlers are swapped for one that notes the signal, which is raised
    again once the block is over. Only the main thread can be interrupted, and only it swaps handlers.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: noted.append(signum)) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if noted:
            signal.raise_signal(noted[0])
