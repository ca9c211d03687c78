"""Backends run population parts and hand their agents' results back to this process as they arrive."""

from __future__ import annotations

import multiprocessing
import traceback
from collections.abc import Sequence
from typing import Protocol

from src.execution.execute import Part, Send, execute

START_METHODS = ("fork", "spawn", "forkserver")


class Backend(Protocol):
    workers: int

    def run(self, parts: Sequence[Part], send: Send) -> None:
        """Execute every part; ``send(key, result)`` in this process for each agent, as it finishes."""


class LocalBackend:
    """Parts in worker processes of this host (``start_method`` fork, spawn or forkserver); in this process
    when there is only one part. A worker that fails stops the others and raises here with its traceback;
    an interrupt here (Ctrl-C, SIGTERM) stops the workers."""

    def __init__(self, workers: int = 2, start_method: str = "fork") -> None:
        if start_method not in START_METHODS:
            raise ValueError(f"start_method must be one of {', '.join(START_METHODS)}, got {start_method!r}")
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers, self.start_method = workers, start_method

    def run(self, parts: Sequence[Part], send: Send) -> None:
        if len(parts) == 1:
            execute(parts[0], send)
            return
        context = multiprocessing.get_context(self.start_method)
        queue = context.SimpleQueue()
        processes = [context.Process(target=_work, args=(part, queue), daemon=True) for part in parts]
        try:
            for process in processes:
                process.start()
            running = len(processes)
            while running:
                kind, *payload = queue.get()
                if kind == "result":
                    send(*payload)
                elif kind == "error":
                    raise RuntimeError(f"a worker process failed:\n{payload[0]}")
                else:
                    running -= 1
        finally:
            for process in processes:
                if process.is_alive():
                    process.terminate()
            for process in processes:
                process.join(timeout=10)
                if process.is_alive():
                    process.kill()
                    process.join()


def _work(part: Part, queue) -> None:
    """A worker process: execute the part, send each result, then "done" (or the error)."""
    try:
        execute(part, lambda key, result: queue.put(("result", key, result)))
        queue.put(("done",))
    except KeyboardInterrupt:  # told to stop: nobody reads any more
        pass
    except BaseException:  # noqa: BLE001  reported to the driver
        queue.put(("error", traceback.format_exc()))
