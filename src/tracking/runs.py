"""The run lifecycle: every MLflow run of this project is opened, recorded and ended here.

A run is RUNNING from ``open`` until one of ``finish``, ``kill`` or ``fail`` ends it; nothing else
changes a run's status. Each store call holds off Ctrl-C and SIGTERM until it returns and the
tracker's list of open runs is updated, so that at any moment the runs this process left RUNNING
are exactly ``Tracker.open_runs``: ``ending_open_runs`` ends them KILLED on an interrupt (FAILED on
an error) and never touches a run that has ended. On a database store, runs are created and
ended many at a time in one transaction (``src.tracking.sqlstore``); on other stores (a tracking
server), through MLflow's client.
"""

from __future__ import annotations

import errno
import logging
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlsplit

import mlflow
import numpy as np
from mlflow.entities import Metric, Param, RunInfo, RunStatus, RunTag, ViewType
from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository
from mlflow.utils.file_utils import local_file_uri_to_path

from src.tracking import sqlstore
from src.tracking.connection import open_experiment, search_all
from src.tracking.credentials import redact, redacted
from src.tracking.interrupts import interrupts_held
from src.tracking.retries import retry, server_lost
from src.tracking.run_schema import Tag
from src.tracking.sqlstore import NewRun

log = logging.getLogger(__name__)
METRICS_PER_CALL = 1000  # MLflow's limit for one log_batch
CLIENT_THREADS = 8


FULL_BELOW = 2**20  # bytes: a filesystem with less free is full (a write failed on it)


@contextmanager
def _artifact_writes(uri: str) -> Iterator[None]:
    """Writes into a run's artifact folder on this host; a full disk names where, and the run (still open) then
    ends FAILED with the error, never FINISHED. torch.save's writer reports a full disk as a RuntimeError (``file
    write failed``, ``unexpected pos``): one raised while the folder's filesystem is full is read as one too."""
    folder = unquote(urlsplit(uri).path)
    try:
        yield
    except (OSError, RuntimeError) as error:
        if isinstance(error, OSError):
            if error.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            where = error.filename2 or error.filename or folder  # where it was writing to
        elif _free_bytes(folder) < FULL_BELOW:
            where = folder
        else:
            raise
        raise OSError(
            errno.ENOSPC,
            f"no space left for the run's artifacts in {where}: free space there (or point the store elsewhere), "
            "then run the same command again (it resumes: the runs FINISHED so far are kept)",
        ) from error


def _free_bytes(folder: str) -> int:
    """The free bytes of the filesystem that holds ``folder`` (or its nearest existing parent)."""
    path = Path(folder)
    while not path.exists() and path != path.parent:
        path = path.parent
    return shutil.disk_usage(path).free


def now_ms() -> int:
    return int(time.time() * 1000)


@dataclass
class Record:
    """What a run gets when it ends: metrics, curves, extra tags and artifact files (name -> text, or a writer).

    A curve is a metric per step: element i at step i + 1, all at ``logged_at``; its non-finite elements are not
    logged (an agent stopped early has NaN after its last episode)."""

    metrics: list[Metric] = field(default_factory=list)
    tags: dict[str, str] = field(default_factory=dict)
    artifacts: dict[str, str | Callable[[Path], None]] = field(default_factory=dict)
    curves: dict[str, np.ndarray] = field(default_factory=dict)
    logged_at: int = field(default_factory=now_ms)

    def all_metrics(self) -> list[Metric]:
        """The curves' points as metrics, then ``metrics``."""
        points = [
            Metric(name, value, self.logged_at, step)
            for name, values in self.curves.items()
            for step, value in sqlstore.curve_points(values)
        ]
        return points + self.metrics


def summary_metrics(values: Mapping[str, float], step: int = 0) -> list[Metric]:
    now = now_ms()
    return [Metric(name, float(value), now, step) for name, value in values.items()]


class Tracker:
    """The runs of one experiment that this process opens; the only code that changes a run's status."""

    def __init__(self, uri: str, experiment: str) -> None:
        self.uri = uri
        self.client, self.experiment_id = open_experiment(uri, experiment)
        self.bulk = sqlstore.sql_engine(self.client) is not None
        self.open_runs: dict[str, str] = {}  # run id -> artifact uri
        self.fresh: set[str] = set()  # open runs created in bulk that logged no metric yet
        self.pool: ThreadPoolExecutor | None = None

    def open(self, runs: Sequence[NewRun], ids: Sequence[str] | None = None) -> list[str]:
        """Create ``runs`` RUNNING (one transaction on a database store); their ids, in order. They start a
        millisecond apart, latest first: MLflow's runs table, which loads the newest runs first, 100 at a time,
        lists them in the order given (a grid's jobs by setup, then seed: a setup's seeds load together).
        ``ids``: the runs' ids, on a database store (``sqlstore.RunExists`` if one exists; elsewhere MLflow
        picks them)."""
        if not runs:
            return []
        runs = [redacted(run) for run in runs]
        now = now_ms()
        starts = [now - i for i in range(len(runs))]
        with interrupts_held():
            if self.bulk:
                created = self._create_bulk(runs, starts, ids)
                self.open_runs |= dict(created)
                self.fresh |= {run_id for run_id, _ in created}
                return [run_id for run_id, _ in created]
            created = list(self._calls().map(self._create, runs, starts))
            self.open_runs |= dict(created)
            return [run_id for run_id, _ in created]

    def list_first(self, run_ids: Sequence[str]) -> None:
        """Make MLflow's runs table, which lists the newest runs first, 100 at a time, list these runs (parents:
        a sweep run and its setup or trial runs) before every run created so far, in the order given: their start
        times become the latest, a millisecond apart. On a database store only: a tracking server's API cannot
        change a start time, so there the parents stay where their start times put them."""
        if not self.bulk or not run_ids:
            return
        latest = now_ms() + len(run_ids)  # after every run created so far (theirs are at most now)
        with interrupts_held():
            retry(sqlstore.set_start_times, self.client, {run_id: latest - i for i, run_id in enumerate(run_ids)})

    def _calls(self) -> ThreadPoolExecutor:
        """Threads for the client's calls, one run each: on a tracking server they wait on the network."""
        if self.pool is None:
            self.pool = ThreadPoolExecutor(CLIENT_THREADS, thread_name_prefix="mlflow-client")
        return self.pool

    def _create_bulk(
        self, runs: Sequence[NewRun], starts: Sequence[int], ids: Sequence[str] | None
    ) -> list[tuple[str, str]]:
        """``sqlstore.create_runs`` made once, however often it is called: ids made here are fixed before the first
        call, so a call whose transaction the database applied but whose reply was lost finds, when called again,
        the runs it made (``RunExists`` on ids no other process holds). Ids given by the caller exist only if
        another process made them: ``RunExists``."""
        fixed = list(ids) if ids is not None else sqlstore.time_ordered_ids(len(runs))
        retried = False

        def create() -> list[tuple[str, str]]:
            nonlocal retried
            first, retried = not retried, True
            try:
                return sqlstore.create_runs(self.client, self.experiment_id, runs, starts, fixed)
            except sqlstore.RunExists:
                if ids is not None or first:
                    raise
                return sqlstore.artifact_uris(self.client, fixed)

        return retry(create)

    def _create(self, run: NewRun, start_time: int) -> tuple[str, str]:
        """``create_run`` and its params, made once: the run carries a key of its own (``Tag.CREATE_KEY``), so a
        create retried after the server made the run but its reply was lost finds that run."""
        key = uuid.uuid4().hex
        tags = dict(run.tags) | {Tag.CREATE_KEY: key}
        retried = False

        def create() -> RunInfo:
            nonlocal retried
            if retried:
                held = f"tags.`{Tag.CREATE_KEY}` = '{key}'"
                found = self.client.search_runs([self.experiment_id], held, ViewType.ALL, max_results=1)
                if found:
                    return found[0].info
            retried = True
            return self.client.create_run(self.experiment_id, start_time=start_time, tags=tags, run_name=run.name).info

        info = retry(create)
        params = [Param(k, v) for k, v in run.params.items()]
        for start in range(0, len(params), 100):
            retry(self.client.log_batch, info.run_id, params=params[start : start + 100])
        return info.run_id, info.artifact_uri

    def reopen(self, run_id: str) -> None:
        """An ended run (a sweep being resumed) RUNNING again."""
        with interrupts_held():
            retry(self.client.update_run, run_id, status="RUNNING")
            self.open_runs[run_id] = retry(self.client.get_run, run_id).info.artifact_uri

    def finish(self, records: Mapping[str, Record]) -> None:
        """Log each run's record and end it FINISHED."""
        self._end(records, RunStatus.FINISHED)

    def kill(self, run_ids: Sequence[str], **tags: str) -> None:
        """End the runs KILLED (interrupted, or stopped early as a pruned trial's are), with extra tags."""
        self._end({i: Record(tags=dict(tags)) for i in run_ids}, RunStatus.KILLED)

    def fail(self, run_ids: Sequence[str]) -> None:
        self._end({i: Record() for i in run_ids}, RunStatus.FAILED)

    def _end(self, records: Mapping[str, Record], status: int) -> None:
        if not records:
            return
        unknown = [i for i in records if i not in self.open_runs]
        if unknown:
            raise ValueError(f"runs {unknown} are not open in this tracker: only an open run can end")
        local = {i for i, r in records.items() if r.artifacts and self.open_runs[i].startswith("file:")}
        for run_id in local:  # a local artifact store: the files straight into the run's folder
            uri = self.open_runs[run_id]
            with _artifact_writes(uri):
                self._stage(records[run_id].artifacts, Path(local_file_uri_to_path(uri)))
        remote = [i for i, r in records.items() if r.artifacts and i not in local]
        if not remote:
            self._end_staged(records, {}, status)
            return
        with tempfile.TemporaryDirectory() as staging:
            folders = {i: self._stage(records[i].artifacts, Path(staging) / i) for i in remote}
            self._end_staged(records, folders, status)

    def _end_staged(self, records: Mapping[str, Record], folders: Mapping[str, Path], status: int) -> None:
        """Runs created in bulk end in one transaction; the others through the client, a pool thread each."""
        fresh = {i: r for i, r in records.items() if i in self.fresh}
        for run_id in fresh.keys() & folders.keys():
            get_artifact_repository(self.open_runs[run_id]).log_artifacts(str(folders[run_id]))
        end = now_ms()
        with interrupts_held():
            if fresh:
                rows = [(i, r.metrics, r.curves, r.logged_at, r.tags) for i, r in fresh.items()]
                retry(sqlstore.finish_runs, self.client, rows, status, end)
            others = [(i, r, folders.get(i)) for i, r in records.items() if i not in self.fresh]
            list(self._calls().map(lambda item: self._end_one(*item, status, end), others))
            for run_id in records:
                del self.open_runs[run_id]
                self.fresh.discard(run_id)

    def _end_one(self, run_id: str, record: Record, folder: Path | None, status: int, end: int) -> None:
        """Through the client (in a pool thread): the staged artifacts, metrics and tags, then the status."""
        if folder is not None:
            retry(self.client.log_artifacts, run_id, str(folder))
        tags = [mlflow.entities.RunTag(k, v) for k, v in record.tags.items()]
        metrics = record.all_metrics()
        for start in range(0, max(len(metrics), 1), METRICS_PER_CALL):
            chunk = metrics[start : start + METRICS_PER_CALL]
            retry(self.client.log_batch, run_id, metrics=chunk, tags=tags if start == 0 else [])
        retry(self.client.set_terminated, run_id, RunStatus.to_string(status), end)

    @staticmethod
    def _stage(artifacts: Mapping[str, str | Callable[[Path], None]], folder: Path) -> Path:
        """The artifact files in ``folder``, made in this thread (matplotlib's pyplot is not thread-safe)."""
        folder.mkdir(parents=True, exist_ok=True)
        for name, content in artifacts.items():
            if callable(content):
                content(folder / name)
            else:
                (folder / name).write_text(content)
        return folder

    def set_tags(self, run_id: str, tags: Mapping[str, str]) -> None:
        """Tags on a run (its status unchanged), in one call, with any password redacted."""
        retry(self.client.log_batch, run_id, tags=[RunTag(key, redact(value)) for key, value in tags.items()])

    def log_metrics(self, run_id: str, values: Mapping[str, float]) -> None:
        """Metrics on an open run (step 0), in one batch."""
        if values:
            retry(self.client.log_batch, run_id, metrics=summary_metrics(values))

    def log_artifacts(self, run_id: str, folder: str, path: str | None = None) -> None:
        retry(self.client.log_artifacts, run_id, folder, path)

    def remove(self, run_ids: Sequence[str]) -> None:
        """Delete runs that hold nothing (e.g. a sweep run whose jobs never started)."""
        retry(sqlstore.remove_runs, self.client, run_ids)
        for run_id in run_ids:
            self.open_runs.pop(run_id, None)

    def end_abandoned(self, run_ids: Sequence[str], reason: str) -> list[str]:
        """End FAILED, tagged ``end_reason``, runs that a dead process left RUNNING (a SIGKILLed driver's sweep run, an
        Optuna worker's trial and sweep runs), with their RUNNING descendants; ended runs and this tracker's own open
        runs are left alone. Descendants end before their parents (one transaction per generation on a database
        store), so that a cleanup killed midway leaves its roots RUNNING, and the next one finds the rest through
        them. The ids ended, in the order they ended."""
        generations: list[list[str]] = []
        seen: set[str] = set()
        generation = [i for i in dict.fromkeys(run_ids) if retry(self.client.get_run, i).info.status == "RUNNING"]
        while generation := [i for i in generation if i not in self.open_runs and i not in seen]:
            seen.update(generation)
            generations.append(generation)
            generation = self._running_children(generation)
        ended = [run_id for generation in reversed(generations) for run_id in generation]
        tags = {Tag.END_REASON: redact(reason)}
        for generation in reversed(generations):
            with interrupts_held():
                if self.bulk:
                    retry(sqlstore.end_runs, self.client, generation, RunStatus.FAILED, now_ms(), tags)
                    continue
                for run_id in generation:
                    retry(self.client.set_tag, run_id, Tag.END_REASON, tags[Tag.END_REASON])
                    retry(self.client.set_terminated, run_id, RunStatus.to_string(RunStatus.FAILED))
        return ended

    def _running_children(self, parents: Sequence[str]) -> list[str]:
        if self.bulk:
            return retry(sqlstore.running_children, self.client, parents)
        found = []
        for parent in parents:
            children = f"tags.`{Tag.PARENT}` = '{parent}' and attributes.status = 'RUNNING'"
            found += [child.info.run_id for child in search_all(self.client, self.experiment_id, children)]
        return found

    def end_open_runs(self, error: BaseException | None) -> None:
        """End every run still open here: KILLED after an interrupt, FAILED after an error; on a server given up
        on, they stay RUNNING, and the sweep's rerun ends them (``end_abandoned``)."""
        if self.open_runs and server_lost():
            log.error("%d runs stay RUNNING on the unreachable tracking server", len(self.open_runs))
        elif self.open_runs:
            interrupted = error is None or isinstance(error, KeyboardInterrupt)
            (self.kill if interrupted else self.fail)(list(self.open_runs))

    @contextmanager
    def ending_open_runs(self) -> Iterator[Tracker]:
        """On the way out of the block by an exception, end the runs left open (see ``end_open_runs``)."""
        try:
            yield self
        except BaseException as error:
            self.end_open_runs(error)
            raise
