"""A multirun as one MLflow sweep run, whatever launcher runs its jobs.

``SweepCallback`` (a Hydra callback, on by default) opens the sweep run at the start
of a multirun, lets every job find it through the environment (so joblib's worker
processes see it too), and at the end writes the setup report and closes the run.
The sweep's identity is the command that launched it, so running the same command
again resumes the same sweep: its finished jobs are skipped.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import logging
import os
import signal
from dataclasses import asdict, dataclass
from typing import Any

from hydra.experimental.callback import Callback
from mlflow.entities import RunStatus
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from src.tracking import open_experiment, retry, run_tags, tracking_uri

log = logging.getLogger(__name__)
ENV = "DDQN_STABILITY_SWEEP"
SUMMARY = ("convergence_stability", "learnings", "mean_return")


@dataclass(frozen=True)
class Sweep:
    uri: str
    experiment_id: str
    sweep_id: str
    run_id: str

    def child_tags(self) -> dict[str, str]:
        return {"sweep_id": self.sweep_id, "mlflow.parentRunId": self.run_id}

    def finished_jobs(self, client: MlflowClient) -> dict[str, dict[str, float]]:
        """{config hash: summary} of the sweep's FINISHED job runs."""
        runs = search_all(client, self.experiment_id, f"tags.sweep_id = '{self.sweep_id}' and tags.run_kind = 'job'")
        return {
            r.data.tags["config_hash"]: {k: r.data.metrics[k] for k in SUMMARY}
            for r in runs
            if r.info.status == "FINISHED"
        }


def search_all(client: MlflowClient, experiment_id: str, filter_string: str) -> list:
    runs, token = [], None
    while True:
        page = retry(client.search_runs, [experiment_id], filter_string, max_results=1000, page_token=token)
        runs += list(page)
        token = page.token
        if not token:
            return runs


def current_sweep(experiment_id: str) -> Sweep | None:
    """The sweep this process's jobs belong to, if any and if it tracks to this experiment."""
    raw = os.environ.get(ENV)
    if not raw:
        return None
    sweep = Sweep(**json.loads(raw))
    return sweep if sweep.experiment_id == experiment_id else None


def sweep_id_of(config: DictConfig) -> str:
    """The command's identity: its overrides and the sweeper's parameters."""
    params = config.hydra.sweeper.get("params")
    identity = {
        "overrides": sorted(config.hydra.overrides.task),
        "params": OmegaConf.to_container(params, resolve=True) if params is not None else {},
        "experiment": config.mlflow.experiment,
    }
    return hashlib.sha1(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()[:12]


class SweepCallback(Callback):
    def __init__(self) -> None:
        self.sweep: Sweep | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        uri = tracking_uri(config.mlflow.tracking_uri)
        client, experiment_id = open_experiment(uri, config.mlflow.experiment)
        sweep_id = sweep_id_of(config)
        existing = search_all(client, experiment_id, f"tags.sweep_id = '{sweep_id}' and tags.run_kind = 'sweep'")
        if existing:
            run_id = existing[0].info.run_id
            retry(client.update_run, run_id, status="RUNNING")
            log.info("resuming sweep %s (MLflow run %s)", sweep_id, run_id)
        else:
            overrides = " ".join(config.hydra.overrides.task)
            tags = run_tags(config.seed, overrides) | {"run_kind": "sweep", "sweep_id": sweep_id}
            tags["sweep_dir"] = str(config.hydra.sweep.dir)
            run_id = retry(client.create_run, experiment_id, tags=tags, run_name=f"sweep-{sweep_id}").info.run_id
            log.info("sweep %s (MLflow run %s)", sweep_id, run_id)
        self.sweep = Sweep(uri, experiment_id, sweep_id, run_id)
        os.environ[ENV] = json.dumps(asdict(self.sweep))
        # `kill` (SIGTERM) unwinds like Ctrl-C, so runs end KILLED rather than RUNNING.
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        atexit.register(self._close, RunStatus.KILLED)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from src.report import report

        assert self.sweep is not None
        report(self.sweep.uri, self.sweep.experiment_id, self.sweep.sweep_id, out_dir=str(config.hydra.sweep.dir))
        self._close(RunStatus.FINISHED)

    def _close(self, status: int) -> None:
        if self.sweep is None:
            return
        client = MlflowClient(self.sweep.uri)
        if retry(client.get_run, self.sweep.run_id).info.status == "RUNNING":
            retry(client.set_terminated, self.sweep.run_id, RunStatus.to_string(status))
        os.environ.pop(ENV, None)
        self.sweep = None


def _raise_keyboard_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")
