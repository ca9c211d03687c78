"""Backends run population parts and hand their agents' results back to this process as they arrive."""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import signal
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Protocol

from src.analysis.parallel import die_with_the_parent
from src.engine.spec import AgentResult
from src.execution.execute import Part, execute

START_METHODS = ("fork", "spawn", "forkserver")
MOST_PER_DELIVERY = 64
Receive = Callable[[list[tuple[int, AgentResult]]], None]  # results (key, result) that have arrived
Starting = Callable[[Part], None]  # called in this process as the part starts, before any of its results arrives


class Backend(Protocol):
    workers: int

    def run(self, parts: Sequence[Part], receive: Receive, starting: Starting) -> None:
        """Execute every part, calling ``starting(part)`` once it is handed to a worker (the driver's work for its
        jobs' starts then overlaps its training) and before any of its results; ``receive`` the agents' results in
        this process as they finish: those that arrived while the previous ones were received come together, so a
        slow receiver gets larger batches."""


class LocalBackend:
    """Parts in worker processes of this host, ``workers`` at a time in the order given (callers put the
    costliest first), each started when a worker is free; in this process, one after another, when
    ``workers`` is 1 or there is one part. ``start_method`` is fork, spawn or forkserver. A worker that
    fails stops the others and raises here with its traceback; an interrupt here stops the workers."""

    def __init__(self, workers: int = 2, start_method: str = "fork") -> None:
        if start_method not in START_METHODS:
            raise ValueError(f"start_method must be one of {', '.join(START_METHODS)}, got {start_method!r}")
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers, self.start_method = workers, start_method

    def run(self, parts: Sequence[Part], receive: Receive, starting: Starting) -> None:
        if self.workers == 1 or len(parts) == 1:
            for part in parts:
                starting(part)
                execute(part, lambda key, result: receive([(key, result)]))
            return
        context = multiprocessing.get_context(self.start_method)
        waiting, workers = list(parts), dict[Connection, BaseProcess]()

        def launch() -> Part:
            part = waiting.pop(0)
            reader, writer = context.Pipe(duplex=False)
            process = context.Process(target=_work, args=(part, writer), daemon=True)
            process.start()
            writer.close()  # the worker holds the only writer: however it ends, its pipe then ends too
            workers[reader] = process
            return part

        try:  # every worker busy before the driver's work for their jobs' starts (results are read after it)
            for part in [launch() for _ in range(min(self.workers, len(waiting)))]:
                starting(part)
            while workers:
                arrived, done, failure = [], [], None
                for reader in multiprocessing.connection.wait(list(workers)):
                    while len(arrived) < MOST_PER_DELIVERY and reader.poll():
                        try:
                            kind, key, result = reader.recv()
                        except EOFError:  # its pipe ended before "done": the worker died (a SIGKILL, the OOM killer)
                            failure = f"a worker process died: {_ended(workers[reader])}"
                            break
                        if kind == "error":
                            failure = f"a worker process failed:\n{key}"
                            break
                        if kind == "done":
                            done.append(reader)
                            break
                        arrived.append((key, result))
                if arrived:  # what arrived before a failure is received all the same
                    receive(arrived)
                if failure is not None:
                    raise RuntimeError(failure)
                for reader in done:
                    reader.close()
                    workers.pop(reader).join()
                    if waiting:
                        starting(launch())
        finally:
            for process in workers.values():
                if process.is_alive():
                    process.terminate()
            for process in workers.values():
                process.join(timeout=10)
                if process.is_alive():
                    process.kill()
                    process.join()


def _ended(process: BaseProcess) -> str:
    """How a worker process ended, e.g. "killed by SIGKILL"."""
    process.join()
    code = process.exitcode
    if code is not None and code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return f"exit code {code}"


def _work(part: Part, pipe: Connection) -> None:
    """A worker process: execute the part, send each result, then "done" (or the error)."""
    die_with_the_parent()  # a SIGKILLed driver leaves no worker training on, then blocking on a full pipe
    try:
        execute(part, lambda key, result: pipe.send(("result", key, result)))
        pipe.send(("done", None, None))
    except KeyboardInterrupt:  # told to stop: nobody reads any more
        pass
    except BaseException:  # noqa: BLE001  reported to the driver
        pipe.send(("error", traceback.format_exc(), None))
