"""Live progress: a tqdm bar on a terminal, a log line at most every 2 s otherwise (files, CI, pipes)."""

from __future__ import annotations

import logging
import sys
import time
from contextlib import ExitStack
from types import TracebackType

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm


class Progress:
    """``done`` of ``total`` ``unit``s with an ETA and extra counts (agents training, trials complete, ...).

    Use it as a context manager: on a terminal, the bar stays at the bottom and log lines print above it; a
    bar opened inside another (a batch's jobs inside a study's trials) shows below it.
    """

    def __init__(self, total: int, unit: str, log: logging.Logger, every: float = 2.0) -> None:
        self.total, self.unit, self.log, self.every = total, unit, log, every
        self.done, self.counts = 0, dict[str, float]()
        self.start = self.last = time.perf_counter()
        self.bar: tqdm | None = None
        self.stack = ExitStack()

    def __enter__(self) -> Progress:
        if sys.stderr.isatty():
            self.stack.enter_context(logging_redirect_tqdm())
            self.bar = self.stack.enter_context(
                tqdm(total=self.total, unit=self.unit, dynamic_ncols=True, leave=False)  # nested bars stack
            )
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        self.stack.close()

    def update(self, done: int = 0, counts: dict[str, float] | None = None) -> None:
        """``done`` more finished; ``counts`` replace the shown counts of the same names."""
        self.done += done
        self.counts.update(counts or {})
        if self.bar is not None:
            self.bar.set_postfix(self.counts, refresh=False)
            self.bar.update(done)
            return
        now = time.perf_counter()
        if now - self.last < self.every and self.done < self.total:
            return
        self.last = now
        elapsed = now - self.start
        eta = f"{elapsed / self.done * (self.total - self.done):.0f}s" if self.done else "?"
        extra = "".join(f", {name} {value}" for name, value in self.counts.items())
        self.log.info(
            "%s finished %d/%d%s, %.0fs elapsed, ETA %s", self.unit, self.done, self.total, extra, elapsed, eta
        )
