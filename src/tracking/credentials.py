"""A tracking server's credentials: never in a URL, never in a run, and a clear message when refused."""

from __future__ import annotations

import configparser
import os
import re
from pathlib import Path
from urllib.parse import urlsplit

import mlflow

from src.tracking.sqlstore import NewRun

_CREDENTIALS = re.compile(r"(?P<scheme>[a-zA-Z][a-zA-Z0-9+.-]*://)(?P<user>[^:/@\s]*):(?P<password>[^@/\s]+)@")


def redact(text: str) -> str:
    """``text`` with the password of every URL in it replaced by ``***`` (``postgresql://user:***@host/db``)."""
    return _CREDENTIALS.sub(r"\g<scheme>\g<user>:***@", text)


def redacted(run: NewRun) -> NewRun:
    """A run whose name, tags and params hold no password: every run is opened through this."""
    return NewRun(
        redact(run.name),
        {k: redact(v) for k, v in run.tags.items()},
        {k: redact(v) for k, v in run.params.items()},
    )


CREDENTIALS_FROM = (
    "set MLFLOW_TRACKING_USERNAME and MLFLOW_TRACKING_PASSWORD in the environment, or put them in MLflow's "
    "credentials file ~/.mlflow/credentials (an [mlflow] section with mlflow_tracking_username and "
    "mlflow_tracking_password)"
)


class TrackingAccessError(PermissionError):
    """The tracking server refused this client: no credentials, wrong ones, or no permission."""


def is_server(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def refuse_url_credentials(uri: str) -> None:
    """A tracking server's credentials never come in its URL (a command line, a config, ``.hydra``, a shell's
    history): only from the environment or MLflow's credentials file."""
    if is_server(uri) and "@" in urlsplit(uri).netloc:
        raise ValueError(f"the tracking URI {redact(uri)} holds credentials: {CREDENTIALS_FROM} instead")


def credentials_given() -> bool:
    """Whether MLflow's client has a username to send: from the environment or its credentials file."""
    if os.environ.get("MLFLOW_TRACKING_USERNAME"):
        return True
    parser = configparser.ConfigParser()
    parser.read(Path("~/.mlflow/credentials").expanduser())
    return parser.has_option("mlflow", "mlflow_tracking_username")


def access_error(uri: str, error: mlflow.exceptions.MlflowException) -> TrackingAccessError | None:
    """What to tell the user when the server answers 401 or 403 (MLflow's ``--app-name basic-auth``), else None."""
    status = error.get_http_status_code()
    if status not in (401, 403):
        return None
    if status == 403:
        what = "accepted the credentials but does not let this user work in the experiment (ask its admin)"
    elif credentials_given():
        what = "rejected the credentials (a wrong username or password)"
    else:
        what = f"asks for credentials and none were given: {CREDENTIALS_FROM}"
    return TrackingAccessError(f"the tracking server {redact(uri)} {what}; nothing was trained")
