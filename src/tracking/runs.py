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

import configparser
import errno
import logging
import os
import re
import signal
import subprocess
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import unquote, urlsplit

import mlflow
import numpy as np
from mlflow.entities import Metric, Param, RunStatus, RunTag
from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository
from mlflow.tracking import MlflowClient
from mlflow.tracking.context.registry import resolve_tags
from mlflow.utils.file_utils import local_file_uri_to_path

from src.tracking import sqlstore
from src.tracking.schema import EXPERIMENT_TAGS, RunKind, Tag
from src.tracking.sqlstore import NewRun

log = logging.getLogger(__name__)
T = TypeVar("T")
PROJECT_ROOT = Path(__file__).resolve().parents[2]
METRICS_PER_CALL = 1000  # MLflow's limit for one log_batch
CLIENT_THREADS = 8


def tracking_uri(configured: str | None = None) -> str:
    """The configured URI, else MLFLOW_TRACKING_URI, else a sqlite store in ./mlruns/ of the working folder."""
    if configured:
        return configured
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{Path.cwd() / 'mlruns' / 'mlflow.db'}"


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


@cache
def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=10)
    except OSError:
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested config -> {"a.b": "value"}, as MLflow params; booleans and None as in YAML (true, null)."""
    flat: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)
    return flat


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def interrupts_held() -> Iterator[None]:
    """Ctrl-C and SIGTERM wait until the block has run: an interrupt inside a store transaction would leave
    it open, holding the write lock that the cleanup then waits for, or lose track of a run it created.

    Python runs signal handlers in the main thread, whichever thread the kernel hands the signal to, so
    masking the signal in this thread (``pthread_sigmask``) holds nothing while another thread (MLflow
    starts some) can take it. The handlers are swapped for one that notes the signal, which is raised
    again once the block is over. Only the main thread can be interrupted, and only it swaps handlers.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: noted.append(signum)) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if noted:
            signal.raise_signal(noted[0])


PATIENCE = "DDQN_STABILITY_SERVER_PATIENCE"  # s to wait for an unreachable tracking server (default 300)
# What MLflow's REST client (once its own retries are spent) and psycopg raise for a server down or restarting.
_UNREACHABLE = re.compile(
    r"Max retries exceeded|Connection (refused|aborted)|Read timed out|error code 50[234]|connection failed"
    r"|server closed the connection|terminating connection|the database system is (starting|shutting|in recovery)"
)
_given_up = threading.Event()  # this process gave up on the server: later calls fail at once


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
    ``$DDQN_STABILITY_SERVER_PATIENCE`` s; then ``TrackingUnreachable``. The caller's results wait meanwhile."""
    started = None
    while True:
        try:
            with interrupts_held():
                result = _retry_locked(call, *args, **kwargs)
        except Exception as error:
            if not unreachable(error):
                raise
            patience = float(os.environ.get(PATIENCE, "300"))
            now = time.monotonic()
            started = now if started is None else started
            what = "the tracking server" if "API request to" in str(error) else "the database"
            if _given_up.is_set() or now - started >= patience:
                _given_up.set()
                raise TrackingUnreachable(
                    f"{what} stayed unreachable for {now - started:.0f} s (patience: {PATIENCE}="
                    f"{patience:.0f}); stopping. Run the same command again once it is back: it resumes the sweep, "
                    f"keeping the jobs recorded FINISHED (last error: {redact(str(error))[:300]})"
                ) from None
            if now == started:
                log.warning("%s is unreachable; waiting up to %.0f s for it (%s)", what, patience, PATIENCE)
            elif int(now - started) // 30 > int(now - started - 2) // 30:
                log.warning("still waiting for %s (%.0f of %.0f s)", what, now - started, patience)
            time.sleep(min(2.0, max(0.0, started + patience - now)))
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


CREDENTIALS_FROM = (
    "set MLFLOW_TRACKING_USERNAME and MLFLOW_TRACKING_PASSWORD in the environment, or put them in MLflow's "
    "credentials file ~/.mlflow/credentials (an [mlflow] section with mlflow_tracking_username and "
    "mlflow_tracking_password)"
)


class TrackingAccessError(PermissionError):
    """The tracking server refused this client: no credentials, wrong ones, or no permission."""


def _is_server(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def refuse_url_credentials(uri: str) -> None:
    """A tracking server's credentials never come in its URL (a command line, a config, ``.hydra``, a shell's
    history): only from the environment or MLflow's credentials file."""
    if _is_server(uri) and "@" in urlsplit(uri).netloc:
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


@cache
def client_for(uri: str) -> MlflowClient:
    """One client per store in this process: a database store is opened (and its schema checked) once."""
    refuse_url_credentials(uri)
    if _is_server(uri):  # MLflow's own retries (about 2 min, silent) short: ours, with a message, take over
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


def base_tags(kind: RunKind, **tags: str | None) -> dict[str, str]:
    """The tags every run of ``kind`` carries, with the given ones (None values left out)."""
    named = {str(Tag(name)): value for name, value in tags.items() if value is not None}
    return {**system_tags(), Tag.KIND: str(kind), **named}


@cache
def system_tags() -> dict[str, str]:
    """MLflow's standard tags for runs started by this process (user, source name and type, as its fluent
    ``start_run`` sets them) and the project's git commit where it is a checkout."""
    commit = git_commit()
    return resolve_tags() | ({Tag.GIT_COMMIT: commit} if commit != "unknown" else {})


@contextmanager
def _artifact_writes(uri: str) -> Iterator[None]:
    """Writes into a run's artifact folder on this host; a full disk names where, and the run (still open) then
    ends FAILED with the error, never FINISHED."""
    try:
        yield
    except OSError as error:
        if error.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        where = error.filename2 or error.filename or unquote(urlsplit(uri).path)  # where it was writing to
        raise OSError(
            error.errno,
            f"no space left for the run's artifacts in {where}: free space there (or point the store elsewhere), "
            "then run the same command again (it resumes: the runs FINISHED so far are kept)",
        ) from error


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
        """Create ``runs`` RUNNING (one transaction on a database store); their ids, in order. Runs of one parent
        start a millisecond apart, latest first: MLflow's runs table (newest first) lists them in the order given.
        ``ids``: the runs' ids, on a database store (``sqlstore.RunExists`` if one exists; elsewhere MLflow
        picks them)."""
        if not runs:
            return []
        runs = [redacted(run) for run in runs]
        now, siblings, starts = now_ms(), Counter[str | None](), []
        for run in runs:
            starts.append(now - siblings[run.tags.get(Tag.PARENT)])
            siblings[run.tags.get(Tag.PARENT)] += 1
        with interrupts_held():
            if self.bulk:
                created = retry(sqlstore.create_runs, self.client, self.experiment_id, runs, starts, ids)
                self.open_runs |= dict(created)
                self.fresh |= {run_id for run_id, _ in created}
                return [run_id for run_id, _ in created]
            created = list(self._calls().map(self._create, runs, starts))
            self.open_runs |= dict(created)
            return [run_id for run_id, _ in created]

    def _calls(self) -> ThreadPoolExecutor:
        """Threads for the client's calls, one run each: on a tracking server they wait on the network."""
        if self.pool is None:
            self.pool = ThreadPoolExecutor(CLIENT_THREADS, thread_name_prefix="mlflow-client")
        return self.pool

    def _create(self, run: NewRun, start_time: int) -> tuple[str, str]:
        create = self.client.create_run
        info = retry(create, self.experiment_id, start_time=start_time, tags=dict(run.tags), run_name=run.name).info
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
        """End FAILED, tagged ``end_reason``, runs that a dead process left RUNNING (a SIGKILLed Optuna worker's
        trial and sweep runs), with their RUNNING descendants; ended runs and this tracker's own open runs are
        left alone. The ids ended, in the order they ended (parents first)."""
        ended: list[str] = []
        todo = list(run_ids)
        while todo:
            run = retry(self.client.get_run, todo.pop(0))
            run_id = run.info.run_id
            if run.info.status != "RUNNING" or run_id in self.open_runs or run_id in ended:
                continue
            children = f"tags.`{Tag.PARENT}` = '{run_id}' and attributes.status = 'RUNNING'"
            todo += [child.info.run_id for child in search_all(self.client, self.experiment_id, children)]
            with interrupts_held():
                retry(self.client.set_tag, run_id, Tag.END_REASON, redact(reason))
                retry(self.client.set_terminated, run_id, RunStatus.to_string(RunStatus.FAILED))
            ended.append(run_id)
        return ended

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
