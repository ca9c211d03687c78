"""MLflow tracking: the local sqlite store, one run per trained agent, logged in batches."""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Mapping
from functools import cache
from pathlib import Path
from typing import Any, TypeVar

import mlflow
import numpy as np
from mlflow.entities import Metric, Param, RunInfo
from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository
from mlflow.tracking import MlflowClient
from sqlalchemy import event

from src.population import AgentResult

T = TypeVar("T")
PROJECT_ROOT = Path(__file__).resolve().parents[1]
CURVE_METRICS = ("episode_return", "episode_length", "loss", "mean_max_q", "grad_steps")


def tracking_uri(configured: str | None = None) -> str:
    """The configured URI, else MLFLOW_TRACKING_URI, else the project's sqlite store under mlruns/."""
    if configured:
        return configured
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{PROJECT_ROOT / 'mlruns' / 'mlflow.db'}"


def open_experiment(uri: str, name: str) -> tuple[MlflowClient, str]:
    """A client and the id of experiment ``name``, created if missing; artifacts go beside a sqlite db."""
    if uri.startswith("sqlite:///"):
        Path(uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    client = MlflowClient(tracking_uri=uri)
    _use_wal(client)
    experiment = client.get_experiment_by_name(name)
    if experiment is not None:
        return client, experiment.experiment_id
    location = None
    if uri.startswith("sqlite:///"):
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
        location = (Path(uri.removeprefix("sqlite:///")).parent / safe).as_uri()
    try:
        return client, client.create_experiment(name, artifact_location=location)
    except mlflow.exceptions.MlflowException:  # created meanwhile by another process
        return client, client.get_experiment_by_name(name).experiment_id


def _use_wal(client: MlflowClient) -> None:
    """sqlite in WAL mode: readers do not block the writer, and a commit need not wait for a full fsync."""
    engine = getattr(client._tracking_client.store, "engine", None)
    if engine is None or engine.dialect.name != "sqlite" or getattr(engine, "_ddqn_wal", False):
        return

    def on_connect(connection: Any, record: Any) -> None:
        cursor = connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    event.listen(engine, "connect", on_connect)
    engine._ddqn_wal = True
    engine.dispose()


def forked_client(uri: str) -> MlflowClient:
    """A client for a forked child: drop the database connections inherited from the parent (SQLAlchemy's rule)."""
    client = MlflowClient(tracking_uri=uri)
    engine = getattr(client._tracking_client.store, "engine", None)
    if engine is not None:
        engine.dispose(close=False)
    return client


@cache
def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=10)
    except OSError:
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested config -> {"a.b": "value"}, as MLflow params."""
    flat: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = str(value)
    return flat


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def retry(call: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Call an MLflow client method, retrying while another process holds the sqlite write lock.

    Ctrl-C and SIGTERM wait until the call has returned: an interrupt inside a store transaction
    would leave it open, holding the write lock that the cleanup (ending runs KILLED) then waits for.
    """
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        for attempt in range(40):
            try:
                return call(*args, **kwargs)
            except Exception as error:  # MlflowException or sqlalchemy's OperationalError
                if "database is locked" not in str(error) or attempt == 39:
                    raise
                time.sleep(0.05 * (attempt + 1))
        raise AssertionError("unreachable")
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def open_run(client: MlflowClient, experiment_id: str, params: Mapping[str, str], tags: Mapping[str, str]) -> RunInfo:
    """A RUNNING run with its params and tags; the caller ends it FINISHED, FAILED or KILLED."""
    info = retry(client.create_run, experiment_id, tags=dict(tags)).info
    retry(client.log_batch, info.run_id, params=[Param(k, v) for k, v in params.items()])
    return info


def log_result(
    client: MlflowClient,
    run: RunInfo,
    result: AgentResult,
    exploration_name: str,
    summary: Mapping[str, float],
    config_yaml: str,
    curve_png: bool,
) -> None:
    """Per-episode curves (step = episode, 1-based) and the summary in one batch; config and figure as artifacts.

    A local store's artifacts are written straight to the run's folder: no store query looks it up.
    """
    now = int(time.time() * 1000)
    curves = {name: getattr(result, name) for name in CURVE_METRICS}
    curves[exploration_name] = result.exploration
    metrics = [
        Metric(name, float(value), now, episode)
        for name, values in curves.items()
        for episode, value in enumerate(values, start=1)
        if np.isfinite(value)  # a pruned trial's agent stops early
    ]
    metrics += [Metric(name, float(value), now, 0) for name, value in summary.items()]
    retry(client.log_batch, run.run_id, metrics=metrics)
    with tempfile.TemporaryDirectory() as folder:
        (Path(folder) / "config.yaml").write_text(config_yaml)
        if curve_png:
            from src.figures import learning_curve

            learning_curve(result.episode_return, Path(folder) / "learning_curve.png", title=summary_title(summary))
        if run.artifact_uri.startswith("file:"):  # a local store: write the files directly
            get_artifact_repository(run.artifact_uri).log_artifacts(folder)
        else:
            retry(client.log_artifacts, run.run_id, folder)


def summary_title(summary: Mapping[str, float]) -> str:
    return ", ".join(f"{k} = {v:.4f}" for k, v in summary.items())


def run_tags(seed: int, overrides: str) -> dict[str, str]:
    return {"seed": str(seed), "overrides": overrides, "mlflow.source.git.commit": git_commit()}
