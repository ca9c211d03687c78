"""A multirun's identity in MLflow: its sweep run, found by the command that launched it, and its finished jobs.

Running the same command again resumes the same sweep: its finished jobs are not trained again.
The sweep reaches every job (joblib's worker processes too) through the environment.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
from dataclasses import asdict, dataclass
from pathlib import Path

from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from src.tracking.runs import search_all
from src.tracking.schema import RunKind, Tag, runs_filter

ENV = "DDQN_STABILITY_SWEEP"
SUMMARY = ("convergence_stability", "learnings", "mean_return")


@dataclass(frozen=True)
class Sweep:
    uri: str
    experiment_id: str
    sweep_id: str
    run_id: str

    def child_tags(self) -> dict[str, str]:
        return {Tag.SWEEP_ID: self.sweep_id, Tag.PARENT: self.run_id}

    def finished_jobs(self, client: MlflowClient) -> dict[str, tuple[str, dict[str, float]]]:
        """{config hash: (run id, summary)} of the sweep's FINISHED job runs."""
        runs = search_all(client, self.experiment_id, runs_filter(RunKind.JOB, self.sweep_id, "FINISHED"))
        return {r.data.tags[Tag.CONFIG_HASH]: (r.info.run_id, {k: r.data.metrics[k] for k in SUMMARY}) for r in runs}

    def install(self) -> None:
        os.environ[ENV] = json.dumps(asdict(self))

    @staticmethod
    def remove() -> None:
        os.environ.pop(ENV, None)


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


def _started(pid: int) -> str | None:
    """When process ``pid`` started (clock ticks since boot, /proc's field 22); None if it is gone or unknown."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def driver_identity() -> str:
    """This process, as a sweep run's ``driver`` tag: host, pid and start time."""
    return f"{socket.gethostname()}/{os.getpid()}/{_started(os.getpid())}"


def driver_gone(identity: str) -> bool:
    """Whether the process a ``driver`` tag names is known to have exited: it ran on this host and its pid is
    gone or now another process's. A driver on another host (or on a host without /proc) may still run."""
    host, _, rest = identity.partition("/")
    pid, _, started = rest.partition("/")
    if host != socket.gethostname() or not pid.isdigit() or started == "None":
        return False
    return _started(int(pid)) != started
