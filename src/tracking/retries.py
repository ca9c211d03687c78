"""Store calls retried: while another process holds sqlite's write lock, and while the tracking server or
database is unreachable, for up to the patience."""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

from src.tracking.credentials import redact
from src.tracking.interrupts import interrupts_held

log = logging.getLogger(__name__)
T = TypeVar("T")


PATIENCE = "DDQN_STABILITY_SERVER_PATIENCE"  # the default of the key mlflow.server_patience (s; else 300)
# What MLflow's REST client (once its own retries are spent) and psycopg raise for a server down or restarting.
_UNREACHABLE = re.compile(
    r"Max retries exceeded|Connection (refused|aborted)|Read timed out|error code 50[234]|connection failed"
    r"|server closed the connection|terminating connection|the database system is (starting|shutting|in recovery)"
)
_given_up = threading.Event()  # this process gave up on the server: later calls fail at once
_patience: list[float] = []  # mlflow.server_patience, once a command's config set it (set_patience)


def set_patience(seconds: float) -> None:
    """This process's patience for an unreachable store: the command's ``mlflow.server_patience``."""
    if seconds < 0:
        raise ValueError(f"mlflow.server_patience must be at least 0 s, got {seconds}")
    _patience[:] = [float(seconds)]


def patience() -> float:
    """The seconds a call waits for an unreachable store: ``mlflow.server_patience``, else
    ``$DDQN_STABILITY_SERVER_PATIENCE``, else 300."""
    return _patience[0] if _patience else float(os.environ.get(PATIENCE, "300"))


class TrackingUnreachable(ConnectionError):
    """The tracking server or database stayed unreachable for longer than the patience."""


def unreachable(error: BaseException | None) -> bool:
    """Whether the error, or one it came from (Optuna wraps SQLAlchemy's), says the server cannot be reached."""
    while error is not None:
        if _UNREACHABLE.search(str(error)):
            return True
        error = error.__cause__ or error.__context__
    return False


def retry(call: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Call a store method with interrupts held, retrying while another process holds the sqlite write lock, and
    waiting (interruptible, with a message every 30 s) while the tracking server is unreachable, for up to
    ``patience()`` s; then ``TrackingUnreachable``. The caller's results wait meanwhile."""
    started = None
    while True:
        try:
            with interrupts_held():
                result = _retry_locked(call, *args, **kwargs)
        except Exception as error:
            if not unreachable(error):
                raise
            waited = patience()
            now = time.monotonic()
            started = now if started is None else started
            what = "the tracking server" if "API request to" in str(error) else "the database"
            if _given_up.is_set() or now - started >= waited:
                _given_up.set()
                raise TrackingUnreachable(
                    f"{what} stayed unreachable for {now - started:.0f} s (patience: mlflow.server_patience="
                    f"{waited:.0f}); stopping. Run the same command again once it is back: it resumes the sweep, "
                    f"keeping the jobs recorded FINISHED (last error: {redact(str(error))[:300]})"
                ) from None
            if now == started:
                log.warning("%s is unreachable; waiting up to %.0f s for it (mlflow.server_patience)", what, waited)
            elif int(now - started) // 30 > int(now - started - 2) // 30:
                log.warning("still waiting for %s (%.0f of %.0f s)", what, now - started, waited)
            time.sleep(min(2.0, max(0.0, started + waited - now)))
            continue
        if started is not None:
            log.warning("the store answers again after %.0f s: carrying on", time.monotonic() - started)
        return result


def _retry_locked(call: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    for attempt in range(40):
        try:
            return call(*args, **kwargs)
        except Exception as error:  # MlflowException or sqlalchemy's OperationalError
            if "database is locked" not in str(error) or attempt == 39:
                raise
            time.sleep(0.05 * (attempt + 1))
    raise AssertionError("unreachable")


def server_lost() -> bool:
    """Whether this process gave up on the tracking server (its open runs cannot be ended there)."""
    return _given_up.is_set()
