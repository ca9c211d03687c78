"""``SweepCallback`` (a Hydra callback, on by default): a multirun is one MLflow sweep run with a report at the end.

It opens the sweep run at the start of a multirun (or reopens it: the same command resumes its
sweep), which the sweeper and the launcher hand to the driver (``sweep_of``), collects each job's outcome from its
``JobReturn`` and at the end writes the setup report from them (from the job runs in MLflow when
the jobs ended in other processes, as joblib's do), then ends the sweep run. ``report`` writes a sweep's report:
its setup runs' metrics, the sweep run's verdict metrics and the report's files as the sweep run's artifacts.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import signal
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from src.execution.batch import JobOutcome
from src.execution.garbage_collector import objects_set_aside
from src.sources.curves import Curves
from src.sources.imports import import_runs
from src.tracking.connection import search_all, store_uri, ui_link
from src.tracking.credentials import redact
from src.tracking.provenance import base_tags
from src.tracking.retries import server_lost
from src.tracking.run_schema import NAMED_ALWAYS, RunKind, Tag, run_name, runs_filter
from src.tracking.runs import Record, Tracker, summary_metrics
from src.tracking.sqlstore import NewRun
from src.tracking.sweep_runs import Lease, Sweep, end_dead_drivers, sweep_id_of

if TYPE_CHECKING:
    from hydra._internal.callbacks import Callbacks

    from src.analysis.replication import Reliability
    from src.analysis.sequential import Plan

log = logging.getLogger(__name__)
JOB_SWEEP = "DDQN_STABILITY_SWEEP"  # the sweep of a job that one of Hydra's own launchers runs alone (``job_sweep``)


class SweepCallback(Callback):
    reads_job_config = False  # its job hook reads the job's return only (hydra_plugins/ddqn_stability/_jobs.py)

    def __init__(self, margins: Mapping[str, float] | None = None) -> None:
        self.margins = margins  # each metric's equivalence margin in the report (hydra.callbacks.sweep.margins)
        self.sweep: Sweep | None = None
        self.sweep_text = ""  # the sweep as JSON, for job_sweep
        self.tracker: Tracker | None = None
        self.outcomes: dict[str, JobOutcome] = {}
        self.created = False  # the sweep run is this command's new one, not a resumed one
        self.lease: Lease | None = None

    def __getstate__(self) -> dict[str, Any]:
        """A copy in another process (joblib's workers get the callbacks with each job) holds no lease: the driver's
        own renews it."""
        return self.__dict__ | {"lease": None}

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        # `kill` (SIGTERM) unwinds like Ctrl-C, so runs end KILLED rather than RUNNING; and whatever is open at
        # exit ends KILLED (the sweep run too, from the moment it exists).
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        atexit.register(self._close, None)
        self.tracker = tracker = Tracker(store_uri(config.mlflow), config.mlflow.experiment)
        sweep_id = sweep_id_of(config)
        sweeps = runs_filter(RunKind.SWEEP, sweep_id)
        # A sweep run still RUNNING belongs to another live process of the same command: never share it; unless
        # that process is gone (SIGKILLed, or it gave up on an unreachable tracking server; on another host, its
        # lease lapsed): its runs end FAILED.
        if config.mlflow.resume and (left := end_dead_drivers(tracker, sweeps)):
            log.warning("sweep %s: %d runs its exited driver left RUNNING ended FAILED", sweep_id, len(left))
        ended = [r for r in search_all(tracker.client, tracker.experiment_id, sweeps) if r.info.status != "RUNNING"]
        if config.mlflow.resume and ended:
            run_id = max(ended, key=lambda r: r.info.start_time).info.run_id
            tracker.reopen(run_id)
            log.info("resuming sweep %s (MLflow run %s)", sweep_id, run_id)
        else:
            if not config.mlflow.resume:  # a fresh replicate: its own identity, so that no job is skipped
                sweep_id = f"{sweep_id}-{uuid.uuid4().hex[:8]}"
            overrides = " ".join(config.hydra.overrides.task)
            tags = base_tags(
                RunKind.SWEEP, sweep_id=sweep_id, overrides=overrides, sweep_dir=str(config.hydra.sweep.dir)
            )
            tags |= Lease.held(config.mlflow.lease_seconds)
            (run_id,) = tracker.open([NewRun(f"sweep-{sweep_id}", tags, {})])
            self.created = True
            log.info("sweep %s (MLflow run %s)", sweep_id, run_id)
        self.lease = Lease(tracker, run_id, config.mlflow.lease_seconds)
        self.lease.start()
        self.sweep = Sweep(tracker.uri, tracker.experiment_id, sweep_id, run_id)
        self.sweep_text = json.dumps(asdict(self.sweep))

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        if self.sweep is not None:  # for ``job_sweep``, in the job's process, while it runs
            os.environ[JOB_SWEEP] = self.sweep_text

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        os.environ.pop(JOB_SWEEP, None)
        if job_return.status == JobStatus.COMPLETED and isinstance(job_return.return_value, JobOutcome):
            outcome = job_return.return_value
            if not outcome.pruned:
                self.outcomes[outcome.run_id] = outcome

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            with objects_set_aside():  # the jobs' configs, alive till the end, stay out of the collector's passes
                self._report(config)
        except Exception as error:  # Hydra would make it a warning, and the command would exit 0
            log.error("the sweep's report failed (%s: %s); its sweep run ended FAILED. Run the same command again: "
                      "a grid resumes its sweep and reports it", type(error).__name__, error)  # fmt: skip
            self._close(None)
            raise SystemExit(1) from error
        self._close(Record())

    def _report(self, config: DictConfig) -> None:
        from src.analysis.jobs import outcome_table  # the analysis (scipy, matplotlib) loads where a sweep ends
        from src.analysis.sequential import plan_of

        assert self.sweep is not None and self.tracker is not None
        jobs = outcome_table(list(self.outcomes.values())) if self.outcomes else None
        if jobs is None and not self._finished_jobs():  # e.g. a study rerun that only confirms, from finished runs
            log.info("sweep %s finished no job: no report", self.sweep.sweep_id)
            return
        with self.tracker.ending_open_runs():  # a report that fails fails the sweep run
            plan = plan_of(config.hydra.sweeper)  # seeds=auto: when each verdict was decided
            folder = str(config.hydra.sweep.dir)
            report(self.tracker, self.sweep, out_dir=folder, jobs=jobs, plan=plan, margins=self.margins)

    def _close(self, record: Record | None) -> None:
        """End the sweep run: FINISHED with ``record``, or (None, at exit after an interrupt or an error)
        KILLED; a new sweep run that no job or trial run joined (an invalid config stopped the multirun before
        any) is deleted, so that nothing is tracked for it."""
        if self.lease is not None:
            self.lease.stop()
        if self.tracker is None or server_lost():  # the rerun ends what is left RUNNING there
            return
        if record is None and self.created and self.sweep is not None and not self._joined():
            self.tracker.remove([self.sweep.run_id])
        elif record is None:
            self.tracker.end_open_runs(None)
        elif self.sweep is not None:
            self.tracker.finish({self.sweep.run_id: record})
        self.sweep = None

    def _finished_jobs(self) -> bool:
        """Whether any job run of the sweep is FINISHED (those of other processes included)."""
        assert self.tracker is not None and self.sweep is not None
        wanted = runs_filter(RunKind.JOB, self.sweep.sweep_id, "FINISHED")
        return bool(self.tracker.client.search_runs([self.tracker.experiment_id], wanted, max_results=1))

    def _joined(self) -> bool:
        """Whether any run belongs to the sweep besides its own."""
        assert self.tracker is not None and self.sweep is not None
        found = self.tracker.client.search_runs(
            [self.tracker.experiment_id], f"tags.{Tag.SWEEP_ID} = '{self.sweep.sweep_id}'", max_results=2
        )
        return any(run.info.run_id != self.sweep.run_id for run in found)


def sweep_of(callbacks: Callbacks) -> Sweep | None:
    """The sweep of a multirun's jobs: the one its sweep callback opened. Hydra hands its callbacks to the sweeper
    and the launcher (``HydraContext.callbacks``), which pass the sweep to the driver."""
    return next((c.sweep for c in callbacks.callbacks if isinstance(c, SweepCallback)), None)


def job_sweep() -> Sweep | None:
    """The sweep of a job that one of Hydra's own launchers (basic, joblib) runs alone. They call the task function
    with the job's config only, so the sweep callback states it in the job's environment while the job runs."""
    raw = os.environ.get(JOB_SWEEP)
    return Sweep(**json.loads(raw)) if raw else None


def report(
    tracker: Tracker,
    sweep: Sweep,
    out_dir: str | None = None,
    jobs: pd.DataFrame | None = None,
    plan: Plan | None = None,
    margins: Mapping[str, float] | None = None,
) -> pd.DataFrame:
    """Aggregate a sweep: its setup runs' metrics, setups.csv and the figures.

    A grid's setup runs exist from when its jobs were planned, and are filled in here; a setup without one (an
    Optuna study's, or a sweep tracked before setups were planned) gets one here, a child of the sweep run.
    ``jobs`` is the sweep's job table from memory; without it, it is read from the sweep's job runs in MLflow.
    ``plan``: the sweep added seeds in batches (``seeds=auto``): the report says when each verdict was decided.
    ``margins``: each metric's equivalence margin (None: ``src.analysis.verdicts.MARGINS``).
    """
    from src.analysis.jobs import job_table
    from src.analysis.report_files import write_outputs
    from src.analysis.tables import analyze, sweep_metrics
    from src.analysis.verdicts import MARGINS

    start = time.perf_counter()
    client, experiment_id = tracker.client, tracker.experiment_id
    if jobs is None:
        jobs = job_table(client, experiment_id, sweep.sweep_id)
    existing = {setup: run.run_id for setup, run in sweep.setup_runs(client).items()}
    params0 = jobs["params"].iloc[0]
    r_min, r_max = float(params0["env.r_min"]), float(params0["env.r_max"])
    table = analyze(jobs, r_min, r_max)
    metric_columns = [c for c in table.columns if c not in ("setup", "seeds", *params0)]
    rows = {row["setup"]: row for _, row in table.iterrows()}
    new = [setup for setup in rows if setup not in existing]
    tags = {setup: sweep.setup_tags(setup) for setup in new}
    named = [
        *(k for k in NAMED_ALWAYS if k in params0),
        *(k for k in params0 if k not in NAMED_ALWAYS and table[k].nunique() > 1),
    ]
    opened = tracker.open(
        [NewRun(run_name({k: rows[s][k] for k in named}), tags[s], {k: str(rows[s][k]) for k in params0}) for s in new]
    )
    run_ids = dict(zip(new, opened, strict=True))
    for setup in rows:
        if setup in existing:  # a rerun of the report updates the setup's run (its params cannot change)
            tracker.reopen(existing[setup])
            run_ids[setup] = existing[setup]
    tracker.finish({run_ids[setup]: setup_record(row, metric_columns) for setup, row in rows.items()})
    folder = Path(out_dir or ".") / "report"
    margins = MARGINS if margins is None else {str(k): float(v) for k, v in margins.items()}
    found, decisions = write_outputs(table, jobs, folder, r_min, r_max, plan=plan, margins=margins)
    tracker.log_metrics(sweep.run_id, sweep_metrics(found, decisions))
    tracker.log_artifacts(sweep.run_id, str(folder), "report")
    log.info(
        "report of sweep %s: %d setups, %d jobs in %.1fs -> %s; in MLflow's UI: %s",
        sweep.sweep_id,
        len(table),
        len(jobs),
        time.perf_counter() - start,
        folder,
        ui_link(tracker.uri, tracker.experiment_id),
    )
    return table


def setup_record(row: pd.Series, metric_columns: list[str]) -> Record:
    """A setup run's record: its row's metrics (those it has)."""
    return Record(metrics=summary_metrics({k: row[k] for k in metric_columns if k in row and pd.notna(row[k])}))


def report_foreign(
    tracker: Tracker,
    curves: Curves,
    write: Callable[[], tuple[list[Reliability], pd.DataFrame]],
    folder: Path,
    import_files: bool,
) -> None:
    """The report of runs another tool trained as MLflow runs: a report run (kind ``report``) with the verdicts'
    metrics and the report's files as artifacts, a setup run per setup as its child with the setup's metrics, and
    (``import_files``) the runs imported as children of their setups (``src.sources.imports``). ``write`` writes
    the report's files into ``folder``: (its verdicts, its setup table)."""
    from src.analysis.tables import sweep_metrics

    paths = sorted(set(curves.table["source_path"]))
    tags = base_tags(RunKind.REPORT, source=curves.source, source_path=redact(", ".join(paths))[:5000])
    (report_id,) = tracker.open([NewRun(f"report-{curves.source}", tags, {})])
    first = curves.table.drop_duplicates("setup").set_index("setup")
    setups = list(first.index)
    opened = tracker.open(
        [
            NewRun(
                run_name(curves.naming(first.loc[s]))[:250] or "all",
                base_tags(RunKind.SETUP, setup=s) | {Tag.PARENT: report_id},
                {k: str(first.at[s, k]) for k in curves.settings},
            )
            for s in setups
        ]
    )
    setup_ids = dict(zip(setups, opened, strict=True))
    if import_files:
        new, held = import_runs(tracker, curves, setup_ids)
        log.info("imported %d runs (%d held already)", len(new), held)
    found, table = write()
    metric_columns = [c for c in table.columns if c not in ("setup", "seeds", *curves.settings)]
    rows = {row["setup"]: row for _, row in table.iterrows()}
    tracker.finish({run_id: setup_record(rows.get(s, pd.Series()), metric_columns) for s, run_id in setup_ids.items()})
    tracker.log_metrics(report_id, sweep_metrics(found))
    tracker.log_artifacts(report_id, str(folder), "report")
    tracker.finish({report_id: Record()})
    log.info("report run %s; in MLflow's UI: %s", report_id, ui_link(tracker.uri, tracker.experiment_id))


def _raise_keyboard_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")
