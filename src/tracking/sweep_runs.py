"""A multirun's identity in MLflow: its sweep run, found by the command that launched it, its setup runs and its
finished jobs.

Running the same command again resumes the same sweep: its finished jobs are not trained again, and its setup
runs are reused.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mlflow.entities import RunInfo
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from src.tracking.connection import search_all
from src.tracking.provenance import base_tags
from src.tracking.retries import retry
from src.tracking.run_schema import RunKind, Tag, runs_filter
from src.tracking.runs import Tracker
from src.tracking.sqlstore import NewRun, RunExists, finished_runs_by_tag, metric_curves, sql_engine

log = logging.getLogger(__name__)
SUMMARY = ("convergence_stability", "learnings", "mean_return")


@dataclass(frozen=True)
class Sweep:
    uri: str
    experiment_id: str
    sweep_id: str
    run_id: str

    def child_tags(self) -> dict[str, str]:
        return {Tag.SWEEP_ID: self.sweep_id, Tag.PARENT: self.run_id}

    def setup_tags(self, setup: str) -> dict[str, str]:
        """The tags of the sweep's setup run of key ``setup`` (``run_schema.setup_of``), a child of the sweep run."""
        return base_tags(RunKind.SETUP, setup=setup) | self.child_tags()

    def finished_jobs(self, client: MlflowClient) -> dict[str, tuple[str, dict[str, float]]]:
        """{config hash: (run id, summary)} of the sweep's FINISHED job runs."""
        if sql_engine(client) is not None:  # a database store: one query, not a run object each
            tags = {Tag.KIND: RunKind.JOB, Tag.SWEEP_ID: self.sweep_id}
            return finished_runs_by_tag(client, self.experiment_id, tags, Tag.CONFIG_HASH, SUMMARY)
        runs = search_all(client, self.experiment_id, runs_filter(RunKind.JOB, self.sweep_id, "FINISHED"))
        return {r.data.tags[Tag.CONFIG_HASH]: (r.info.run_id, {k: r.data.metrics[k] for k in SUMMARY}) for r in runs}

    def setup_runs(self, client: MlflowClient) -> dict[str, RunInfo]:
        """{setup key: run} of the sweep's setup runs."""
        runs = search_all(client, self.experiment_id, runs_filter(RunKind.SETUP, self.sweep_id))
        return {r.data.tags[Tag.SETUP]: r.info for r in runs}

    def open_setups(self, tracker: Tracker, wanted: Mapping[str, NewRun]) -> dict[str, str]:
        """{setup key: run id}: the sweep's setup run of each key of ``wanted`` (key -> the run to create where the
        sweep has none), RUNNING in ``tracker`` unless another process has it RUNNING: an ended one reopened, a
        missing one created in ``wanted``'s order. On a database store a new run's id derives from the sweep run
        and the key, so that processes planning one setup at once (joblib's workers) create one run."""
        found = self.setup_runs(tracker.client)
        missing = [key for key in wanted if key not in found]
        try:
            ids = [uuid.uuid5(uuid.NAMESPACE_URL, f"{self.run_id}/{key}").hex for key in missing]
            created = tracker.open([wanted[key] for key in missing], ids)
        except RunExists:  # another process created some meanwhile: theirs, and the others (deleted ones) anew
            found = self.setup_runs(tracker.client)
            missing = [key for key in wanted if key not in found]
            created = tracker.open([wanted[key] for key in missing])
        for key in wanted.keys() & found.keys():
            if found[key].status != "RUNNING":
                tracker.reopen(found[key].run_id)
        return {key: found[key].run_id for key in wanted if key in found} | dict(zip(missing, created, strict=True))


def sweep_in(sweep: Sweep | None, experiment_id: str) -> Sweep | None:
    """``sweep`` if it tracks to the experiment, else None: jobs tracked to another experiment join no sweep."""
    return sweep if sweep is not None and sweep.experiment_id == experiment_id else None


def finished_job_curves(
    client: MlflowClient, experiment_id: str, sweep_id: str, key: str
) -> list[tuple[str, dict[str, str], np.ndarray, dict[str, float]]]:
    """(run id, params, metric ``key`` by step, summary metrics) of each of the sweep's FINISHED job runs."""
    runs = search_all(client, experiment_id, runs_filter(RunKind.JOB, sweep_id, "FINISHED"))
    curves = metric_curves(client, [r.info.run_id for r in runs], key)
    return [(r.info.run_id, r.data.params, curves[r.info.run_id], r.data.metrics) for r in runs]


def find_sweep(tracker: Tracker, sweep_id: str | None) -> Sweep:
    """The sweep ``sweep_id`` of the tracker's experiment, or its latest sweep."""
    found = retry(
        tracker.client.search_runs,
        [tracker.experiment_id],
        runs_filter(RunKind.SWEEP, sweep_id),
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    if not found:
        raise SystemExit(f"no sweep {sweep_id or ''} in experiment {tracker.experiment_id}")
    run = found[0]
    return Sweep(tracker.uri, tracker.experiment_id, run.data.tags[Tag.SWEEP_ID], run.info.run_id)


# Overrides of how to reach the store and hold runs, not of what runs: a rerun that waits longer for the server
# resumes the same sweep.
NOT_IDENTITY = ("mlflow.server_patience=", "mlflow.lease_seconds=")


def sweep_id_of(config: DictConfig) -> str:
    """The command's identity: its overrides (but ``NOT_IDENTITY``) and the sweeper's parameters."""
    params = config.hydra.sweeper.get("params")
    overrides = [o for o in config.hydra.overrides.task if not o.lstrip("+~").startswith(NOT_IDENTITY)]
    identity = {
        "overrides": sorted(overrides),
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


def driver_gone(tags: Mapping[str, str]) -> bool:
    """Whether the driver of a sweep run with these tags is known to have exited. On this host: its pid is gone or
    now another process's. On another host: its lease (``lease_until``) has lapsed; this takes the hosts' clocks to
    agree within the lease. A run without a lease, on another host or one without /proc, may still have a driver."""
    host, _, rest = tags.get(Tag.DRIVER, "").partition("/")
    pid, _, started = rest.partition("/")
    if host == socket.gethostname() and pid.isdigit() and started != "None":
        return _started(int(pid)) != started
    lease = tags.get(Tag.LEASE)
    return lease is not None and float(lease) < time.time()


def end_dead_drivers(tracker: Tracker, sweeps_filter: str) -> list[str]:
    """End FAILED (``end_reason``) the RUNNING sweep runs matching ``sweeps_filter`` whose driver exited, with every
    run they left RUNNING (``Tracker.end_abandoned``); the ids ended."""
    ended = []
    for run in search_all(tracker.client, tracker.experiment_id, f"{sweeps_filter} and attributes.status = 'RUNNING'"):
        if run.info.run_id not in tracker.open_runs and driver_gone(run.data.tags):
            driver = run.data.tags.get(Tag.DRIVER, "")
            reason = f"its driver {driver} exited without ending it (killed, or the tracking server was down)"
            ended += tracker.end_abandoned([run.info.run_id], reason)
    return ended


class Lease:
    """A driver's hold on its sweep run: from ``start`` to ``stop``, a thread renews the run's ``lease_until`` tag every
    third of ``seconds``. A rerun on another host tells a dead driver from a live one by it (``driver_gone``)."""

    def __init__(self, tracker: Tracker, run_id: str, seconds: float) -> None:
        if seconds <= 0:
            raise ValueError(f"mlflow.lease_seconds must be positive, got {seconds}")
        self.tracker, self.run_id, self.seconds = tracker, run_id, seconds
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self._renew, daemon=True)

    @staticmethod
    def held(seconds: float) -> dict[str, str]:
        """The tags that hold a run for ``seconds`` from now: this driver's identity and the lease's end."""
        return {Tag.DRIVER: driver_identity(), Tag.LEASE: f"{time.time() + seconds:.3f}"}

    def start(self) -> None:
        """Hold the run from now: its tags now, then renewed in the background until ``stop``."""
        self.tracker.set_tags(self.run_id, self.held(self.seconds))
        self.thread.start()

    def stop(self) -> None:
        self.stop_event.set()
        if self.thread.is_alive():
            self.thread.join()

    def _renew(self) -> None:
        while not self.stop_event.wait(self.seconds / 3):
            try:
                self.tracker.set_tags(self.run_id, self.held(self.seconds))
            except Exception as error:  # the store gone for longer than the patience: the command stops anyway
                log.warning("the lease of sweep run %s was not renewed (%s)", self.run_id, error)
                return
