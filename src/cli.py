"""What the commands share: an expected failure ends a command with one message and exit status 1, no traceback.

Expected failures are those whose message says all a user needs: an invalid config or override, a bad curve
source, a tracking server that refuses this client or stays unreachable, a full disk. ``HYDRA_FULL_ERROR=1`` shows
the traceback, as Hydra's own convention has it; any other error keeps its traceback.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable

from hydra.errors import HydraException

from src.config.check import ConfigError
from src.sources.curves import SourceError
from src.tracking.credentials import TrackingAccessError
from src.tracking.retries import TrackingUnreachable

EXPECTED = (ConfigError, SourceError, TrackingAccessError, TrackingUnreachable, HydraException)


def expected(error: BaseException) -> bool:
    """Whether ``error`` is a failure the user can act on from its message alone."""
    return isinstance(error, EXPECTED) or (isinstance(error, OSError) and error.errno == errno.ENOSPC)


def message(error: BaseException) -> str:
    """The error's message, with its cause's where Hydra wraps one ("Error merging override agent.lr=abc" says
    which override, its cause why)."""
    cause = error.__cause__
    return f"{error}\n{cause}" if isinstance(error, HydraException) and cause is not None else str(error)


def run_command(app: Callable[[], object]) -> None:
    """Run a ``@hydra.main`` app. Hydra prints a failure's traceback itself unless ``HYDRA_FULL_ERROR`` is set, in
    which case it raises the error instead: so it is set while the app runs, and an expected failure becomes one
    line on stderr (``error: ...``) and exit status 1. Where the user set ``HYDRA_FULL_ERROR=1``, it is raised as
    it is, traceback included."""
    full = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        app()
    except Exception as error:
        if full == "1" or not expected(error):
            raise
        raise SystemExit(f"error: {message(error)}") from None
    finally:
        if full is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = full
