"""Where runs are tracked: the tracking URI, one client per store, the project's experiment, its links and search."""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path
from typing import Any

import mlflow
from mlflow.tracking import MlflowClient

from src.tracking import sqlstore
from src.tracking.credentials import access_error, is_server, redact, refuse_url_credentials
from src.tracking.retries import retry, set_patience
from src.tracking.run_schema import EXPERIMENT_TAGS


def tracking_uri(configured: str | None = None) -> str:
    """The configured URI, else MLFLOW_TRACKING_URI, else a sqlite store in ./mlruns/ of the working folder."""
    if configured:
        return configured
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{Path.cwd() / 'mlruns' / 'mlflow.db'}"


def store_uri(store: Any) -> str:
    """The tracking URI of a command's ``mlflow`` config (``tracking_uri``), whose ``server_patience`` becomes this
    process's patience for an unreachable store (``src.tracking.retries``)."""
    set_patience(float(store.server_patience))
    return tracking_uri(store.tracking_uri)


@cache
def client_for(uri: str) -> MlflowClient:
    """One client per store in this process: a database store is opened (and its schema checked) once."""
    refuse_url_credentials(uri)
    if is_server(uri):  # MLflow's own retries (about 2 min, silent) short: ours, with a message, take over
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR", "1")
    if uri.startswith("sqlite:///"):
        Path(uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    client = MlflowClient(tracking_uri=uri)
    sqlstore.use_wal(client)
    return client


def open_experiment(uri: str, name: str) -> tuple[MlflowClient, str]:
    """A client and the id of experiment ``name``, created if missing; artifacts go beside a sqlite db. The
    experiment is tagged a model-training one, so that MLflow's UI opens it on its runs (not as GenAI)."""
    client = client_for(uri)
    try:
        experiment = retry(client.get_experiment_by_name, name)
    except mlflow.exceptions.MlflowException as error:
        refused = access_error(uri, error)
        if refused is None:
            raise
        raise refused from None
    if experiment is None:
        location = None
        if uri.startswith("sqlite:///"):
            safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
            location = (Path(uri.removeprefix("sqlite:///")).parent / safe).as_uri()
        try:
            return client, retry(client.create_experiment, name, artifact_location=location, tags=EXPERIMENT_TAGS)
        except mlflow.exceptions.MlflowException:  # created meanwhile by another process
            experiment = retry(client.get_experiment_by_name, name)
    for key, value in EXPERIMENT_TAGS.items():
        if experiment.tags.get(key) != value:  # an experiment made before the tag existed, or by another tool
            retry(client.set_experiment_tag, experiment.experiment_id, key, value)
    return client, experiment.experiment_id


def ui_link(uri: str, experiment_id: str) -> str:
    """Where MLflow's UI shows the experiment's runs. ``workflowType=machine_learning`` opens its runs table: the
    3.18 UI lands on its GenAI pages by default, whatever the experiment's kind."""
    page = f"#/experiments/{experiment_id}/runs?workflowType=machine_learning"
    if uri.startswith(("http://", "https://")):
        return f"{redact(uri.rstrip('/'))}/{page}"
    return f"`mlflow ui --backend-store-uri {redact(uri)}`, then http://127.0.0.1:5000/{page}"


def search_all(client: MlflowClient, experiment_id: str, filter_string: str) -> list:
    """Every run of the experiment that matches the filter (all pages)."""
    runs, token = [], None
    while True:
        page = retry(client.search_runs, [experiment_id], filter_string, max_results=1000, page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs
