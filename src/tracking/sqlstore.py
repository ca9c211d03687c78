"""The one module that reaches into MLflow's SQLAlchemy store (sqlite, PostgreSQL, ...).

MLflow's client writes one run at a time, and its ORM builds an object per metric value: about
30 ms for a job's 300 per-episode values on sqlite, which dominated a 760-job grid. Here many
runs are written in one transaction with SQLAlchemy Core, into MLflow's own tables (its ORM
models name them), exactly as ``create_run``, ``log_batch`` and ``set_terminated`` would write
them. ``tests/test_tracking.py`` checks that runs written here read back through MLflow's public
API exactly as runs written by MLflow's client; it fails loudly if MLflow changes its schema.
"""

from __future__ import annotations

import atexit
import math
import secrets
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sqlalchemy
from mlflow.entities import Metric, RunStatus
from mlflow.store.tracking.dbmodels.models import SqlLatestMetric, SqlMetric, SqlParam, SqlRun, SqlTag
from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore
from mlflow.tracking import MlflowClient
from mlflow.utils.uri import append_to_uri_path


def store_of(client: MlflowClient) -> Any:
    """The client's tracking store (MLflow keeps it behind a private attribute)."""
    return client._tracking_client.store


def sql_engine(client: MlflowClient) -> sqlalchemy.Engine | None:
    """The SQLAlchemy engine of a database-backed store, else None (e.g. a tracking server over REST)."""
    store = store_of(client)
    return store.engine if isinstance(store, SqlAlchemyStore) else None


# A grid's metric rows go into three B-trees each: a larger page cache and fewer write-ahead-log checkpoints (each
# copies the log back into the database) make its inserts cheaper (2.28 million rows measured alone: 20.8 -> 16.3 s).
SQLITE_CACHE_KIB = 65536
SQLITE_CHECKPOINT_PAGES = 10000


def _sqlite_pragmas(connection: Any, record: Any) -> None:
    cursor = connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.execute(f"PRAGMA cache_size=-{SQLITE_CACHE_KIB}")
    cursor.execute(f"PRAGMA wal_autocheckpoint={SQLITE_CHECKPOINT_PAGES}")
    cursor.close()


def remove_runs(client: MlflowClient, run_ids: Sequence[str]) -> None:
    """Delete runs for good where the store is a database (MLflow's own deletion, the one ``mlflow gc`` uses,
    private), else mark them deleted (a tracking server)."""
    store = store_of(client)
    for run_id in run_ids:
        if isinstance(store, SqlAlchemyStore):
            store._hard_delete_run(run_id)
        else:
            client.delete_run(run_id)


def use_wal(client: MlflowClient) -> None:
    """sqlite in WAL mode: readers do not block the writer, and a commit need not wait for a full fsync. Its
    connections are closed at exit, which writes the log back into the database file, whatever the garbage
    collector does with the store's objects (``src.execution.garbage_collector.skip_last_pass``)."""
    engine = sql_engine(client)
    if (
        engine is None
        or engine.dialect.name != "sqlite"
        or sqlalchemy.event.contains(engine, "connect", _sqlite_pragmas)
    ):
        return
    sqlalchemy.event.listen(engine, "connect", _sqlite_pragmas)
    engine.dispose()
    atexit.register(engine.dispose)


@dataclass(frozen=True)
class NewRun:
    """A run to create, RUNNING, with its tags and params."""

    name: str
    tags: Mapping[str, str]
    params: Mapping[str, str]


class RunExists(Exception):
    """A run of the ids given to ``create_runs`` exists already (another process created it meanwhile)."""


def time_ordered_ids(count: int) -> list[str]:
    """``count`` run ids (32 hex digits, as MLflow's) that sort by creation: UUID version 7 (RFC 9562), the time
    in ms, then a counter from a random start. New runs' rows then go to the end of the metrics table's run-id
    indexes rather than all over them (MLflow's random ids make every insert of a large grid touch another page)."""
    millis, start = time.time_ns() // 1_000_000, secrets.randbits(61)
    return [uuid.UUID(int=(millis << 80) | (0x7 << 76) | (0b10 << 62) | (start + i)).hex for i in range(count)]


def create_runs(
    client: MlflowClient,
    experiment_id: str,
    runs: Sequence[NewRun],
    start_times: Sequence[int],
    ids: Sequence[str] | None = None,
) -> list[tuple[str, str]]:
    """Create ``runs`` RUNNING in one transaction, as ``MlflowClient.create_run`` then ``log_batch(params)``;
    their ids (``ids`` if given, else time-ordered ones) and artifact URIs. Raises ``RunExists``, creating none, when
    a run of ``ids`` exists."""
    engine = sql_engine(client)
    assert engine is not None
    location = client.get_experiment(experiment_id).artifact_location
    ids = list(ids) if ids is not None else time_ordered_ids(len(runs))
    uris = [append_to_uri_path(location, run_id, SqlAlchemyStore.ARTIFACTS_FOLDER_NAME) for run_id in ids]
    rows = [
        {
            "run_uuid": run_id,
            "name": run.name,
            "artifact_uri": uri,
            "experiment_id": int(experiment_id),
            "source_type": "UNKNOWN",
            "source_name": "",
            "entry_point_name": "",
            "user_id": run.tags.get("mlflow.user", "unknown"),
            "status": RunStatus.to_string(RunStatus.RUNNING),
            "start_time": start,
            "end_time": None,
            "deleted_time": None,
            "source_version": "",
            "lifecycle_stage": "active",
        }
        for run_id, uri, run, start in zip(ids, uris, runs, start_times, strict=True)
    ]
    tags = [
        (key, value, run_id)
        for run_id, run in zip(ids, runs, strict=True)
        for key, value in {**run.tags, "mlflow.runName": run.name}.items()
    ]
    params = [(key, value, run_id) for run_id, run in zip(ids, runs, strict=True) for key, value in run.params.items()]
    try:
        with engine.begin() as connection:
            connection.execute(sqlalchemy.insert(SqlRun.__table__), rows)
            _insert(connection, SqlTag, tags)
            _insert(connection, SqlParam, params)
    except sqlalchemy.exc.IntegrityError as error:
        raise RunExists(str(error.orig)) from None
    return list(zip(ids, uris, strict=True))


def artifact_uris(client: MlflowClient, ids: Sequence[str]) -> list[tuple[str, str]]:
    """(id, artifact URI) of each of the runs ``ids``, which exist, in the order given."""
    engine = sql_engine(client)
    assert engine is not None
    runs, found = SqlRun.__table__, {}
    with engine.connect() as connection:
        for start in range(0, len(ids), 500):
            chunk = list(ids[start : start + 500])
            query = sqlalchemy.select(runs.c.run_uuid, runs.c.artifact_uri).where(runs.c.run_uuid.in_(chunk))
            found |= dict(connection.execute(query).all())
    missing = [i for i in ids if i not in found]
    if missing:
        raise RunExists(f"only some of the runs exist: {missing[:5]} do not")
    return [(i, found[i]) for i in ids]


def curve_points(values: np.ndarray) -> list[tuple[int, float]]:
    """A curve's logged points: (step, value) of its finite elements, element i at step i + 1."""
    steps = np.flatnonzero(np.isfinite(values))
    return list(zip((steps + 1).tolist(), np.asarray(values, dtype=float)[steps].tolist(), strict=True))


def finish_runs(
    client: MlflowClient,
    records: Sequence[tuple[str, Sequence[Metric], Mapping[str, np.ndarray], int, Mapping[str, str]]],
    status: int,
    end_time: int,
) -> None:
    """For each (run id, metrics, curves, curves' timestamp, tags) of runs created by ``create_runs`` that logged
    no metric yet: log the curves (``Record``), the metrics and the tags, and end the run with ``status``, all in
    one transaction (``log_batch``, ``set_terminated``). Called again after that transaction was applied but its
    reply lost (``retry``), it finds every run ended at ``end_time`` with ``status`` and adds nothing."""
    engine = sql_engine(client)
    assert engine is not None
    store = store_of(client)
    metric_rows, latest, tags = [], {}, []
    for run_id, metrics, curves, logged_at, run_tags in records:
        for key, values in curves.items():  # finite values, at increasing steps: the last is the latest
            points = curve_points(values)
            metric_rows += [(key, value, logged_at, step, False, run_id) for step, value in points]
            if points:
                latest[run_id, key] = metric_rows[-1]
        for metric in metrics:
            is_nan, value = store.sanitize_metric_value(float(metric.value))
            row = (metric.key, value, metric.timestamp, metric.step, is_nan, run_id)
            metric_rows.append(row)
            best = latest.get((run_id, metric.key))
            if best is None or (row[3], row[2], row[1]) > (best[3], best[2], best[1]):
                latest[run_id, metric.key] = row
        tags += [(key, value, run_id) for key, value in run_tags.items()]
    run_ids = [run_id for run_id, *_ in records]
    try:
        with engine.begin() as connection:
            _insert(connection, SqlMetric, metric_rows)
            _insert(connection, SqlLatestMetric, list(latest.values()))
            _insert(connection, SqlTag, tags)
            _end(connection, run_ids, status, end_time)
    except sqlalchemy.exc.IntegrityError:  # its rows are there: applied before, or not this call's runs
        if not _ended(engine, run_ids, status, end_time):
            raise


def _ended(engine: sqlalchemy.Engine, run_ids: list[str], status: int, end_time: int) -> bool:
    """Whether every run of ``run_ids`` ended with ``status`` at ``end_time``."""
    table, ended = SqlRun.__table__, 0
    with engine.connect() as connection:
        for start in range(0, len(run_ids), 500):
            chunk = run_ids[start : start + 500]
            query = sqlalchemy.select(sqlalchemy.func.count()).where(
                table.c.run_uuid.in_(chunk),
                table.c.status == RunStatus.to_string(status),
                table.c.end_time == end_time,
            )
            ended += connection.execute(query).scalar_one()
    return ended == len(run_ids)


METRIC_COLUMNS = ("key", "value", "timestamp", "step", "is_nan", "run_uuid")
COLUMNS = {"metrics": METRIC_COLUMNS, "latest_metrics": METRIC_COLUMNS, "tags": ("key", "value", "run_uuid")}
COLUMNS |= {"params": COLUMNS["tags"]}


def _insert(connection: sqlalchemy.Connection, model: Any, rows: list[tuple]) -> None:
    """Insert rows (tuples in the order of ``COLUMNS``): straight through the driver on sqlite (SQLAlchemy's
    executemany prepares each row's parameters in Python: most of the time of a grid's 2 million metric rows),
    else through SQLAlchemy Core, which batches them into multi-row statements."""
    if not rows:
        return
    table = model.__table__
    columns = COLUMNS[table.name]
    if connection.dialect.name == "sqlite":
        marks = ", ".join("?" * len(columns))
        connection.exec_driver_sql(f"INSERT INTO {table.name} ({', '.join(columns)}) VALUES ({marks})", rows)
    else:
        connection.execute(sqlalchemy.insert(table), [dict(zip(columns, row, strict=True)) for row in rows])


def _end(connection: sqlalchemy.Connection, run_ids: list[str], status: int, end_time: int) -> None:
    table = SqlRun.__table__
    for start in range(0, len(run_ids), 500):  # bound the parameters of one statement
        chunk = run_ids[start : start + 500]
        connection.execute(
            sqlalchemy.update(table)
            .where(table.c.run_uuid.in_(chunk), table.c.status == RunStatus.to_string(RunStatus.RUNNING))
            .values(status=RunStatus.to_string(status), end_time=end_time)
        )


def running_children(client: MlflowClient, parent_ids: Sequence[str]) -> list[str]:
    """The RUNNING runs whose parent (``mlflow.parentRunId``) is one of ``parent_ids``: one Core query per 500
    parents (``search_runs`` builds every run's params, tags and metrics: minutes for a killed 1,000-seed sweep)."""
    engine = sql_engine(client)
    assert engine is not None
    runs, tag = SqlRun.__table__, SqlTag.__table__
    parent = (tag.c.run_uuid == runs.c.run_uuid) & (tag.c.key == "mlflow.parentRunId")
    found: list[str] = []
    with engine.connect() as connection:
        for start in range(0, len(parent_ids), 500):  # bound the parameters of one statement
            chunk = list(parent_ids[start : start + 500])
            query = sqlalchemy.select(runs.c.run_uuid).join(tag, parent)
            query = query.where(
                tag.c.value.in_(chunk),
                runs.c.status == RunStatus.to_string(RunStatus.RUNNING),
                runs.c.lifecycle_stage == "active",
            )
            found += [run_id for (run_id,) in connection.execute(query)]
    return found


def end_runs(client: MlflowClient, run_ids: Sequence[str], status: int, end_time: int, tags: Mapping[str, str]) -> None:
    """End those of ``run_ids`` that are RUNNING with ``status`` at ``end_time``, each with ``tags`` (replacing values
    it holds), in one transaction (``set_tag`` and ``set_terminated`` on each); the others are left as they are."""
    engine = sql_engine(client)
    assert engine is not None
    runs, table = SqlRun.__table__, SqlTag.__table__
    is_running = runs.c.status == RunStatus.to_string(RunStatus.RUNNING)
    with engine.begin() as connection:
        running: list[str] = []
        for start in range(0, len(run_ids), 500):  # bound the parameters of one statement
            query = sqlalchemy.select(runs.c.run_uuid).where(runs.c.run_uuid.in_(run_ids[start : start + 500]))
            running += [run_id for (run_id,) in connection.execute(query.where(is_running))]
        for start in range(0, len(running), 500):
            chunk = running[start : start + 500]
            connection.execute(sqlalchemy.delete(table).where(table.c.run_uuid.in_(chunk), table.c.key.in_(list(tags))))
        _insert(connection, SqlTag, [(key, value, run_id) for run_id in running for key, value in tags.items()])
        _end(connection, running, status, end_time)


def set_start_times(client: MlflowClient, start_times: Mapping[str, int]) -> None:
    """Set runs' start times, in one transaction (MLflow's API cannot change a run's start time)."""
    engine = sql_engine(client)
    assert engine is not None
    table = SqlRun.__table__
    with engine.begin() as connection:
        connection.execute(
            sqlalchemy.update(table).where(table.c.run_uuid == sqlalchemy.bindparam("run")),
            [{"run": run_id, "start_time": start} for run_id, start in start_times.items()],
        )


def finished_runs_by_tag(
    client: MlflowClient, experiment_id: str, tags: Mapping[str, str], key: str, metrics: Sequence[str]
) -> dict[str, tuple[str, dict[str, float]]]:
    """{tag ``key``'s value: (run id, {metric: latest value})} of the experiment's active FINISHED runs that hold
    ``tags``: what ``search_runs`` gives for them, in one Core query (MLflow's ORM builds every run's params, tags
    and metrics: about 3 ms a run)."""
    engine = sql_engine(client)
    assert engine is not None
    runs, tag, latest = SqlRun.__table__, SqlTag.__table__, SqlLatestMetric.__table__
    wanted = [tag.alias(f"t{i}") for i in range(len(tags))]
    keyed = tag.alias("keyed")
    query = sqlalchemy.select(runs.c.run_uuid, keyed.c.value).join(
        keyed, (keyed.c.run_uuid == runs.c.run_uuid) & (keyed.c.key == key)
    )
    for alias, (name, value) in zip(wanted, tags.items(), strict=True):
        same = (alias.c.run_uuid == runs.c.run_uuid) & (alias.c.key == name) & (alias.c.value == value)
        query = query.join(alias, same)
    query = query.where(
        runs.c.experiment_id == int(experiment_id),
        runs.c.status == RunStatus.to_string(RunStatus.FINISHED),
        runs.c.lifecycle_stage == "active",
    )
    with engine.connect() as connection:
        found = {run_id: value for run_id, value in connection.execute(query)}
        values: dict[str, dict[str, float]] = {run_id: {} for run_id in found}
        ids = list(found)
        for start in range(0, len(ids), 500):  # bound the parameters of one statement
            rows = connection.execute(
                sqlalchemy.select(latest.c.run_uuid, latest.c.key, latest.c.value, latest.c.is_nan).where(
                    latest.c.run_uuid.in_(ids[start : start + 500]), latest.c.key.in_(list(metrics))
                )
            )
            for run_id, name, value, is_nan in rows:
                values[run_id][name] = math.nan if is_nan else float(value)
    return {value: (run_id, values[run_id]) for run_id, value in found.items()}


def metric_curves(client: MlflowClient, run_ids: list[str], key: str) -> dict[str, np.ndarray]:
    """Metric ``key`` of each run as an array ordered by step (``metric_points`` without the steps)."""
    return {run_id: values for run_id, (_, values) in metric_points(client, run_ids, key).items()}


def metric_points(client: MlflowClient, run_ids: list[str], key: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Metric ``key`` of each run as (steps, values) ordered by step: one Core query per 500 runs on a database
    store (MLflow's bulk history builds an ORM object per value: 27 s for 7,600 runs of 50 values), else the
    client."""
    points: dict[str, list[tuple[int, float]]] = {run_id: [] for run_id in run_ids}
    engine = sql_engine(client)
    if engine is None:
        for run_id in run_ids:
            points[run_id] = [(m.step, m.value) for m in client.get_metric_history(run_id, key)]
    else:
        table = SqlMetric.__table__
        columns = (table.c.run_uuid, table.c.step, table.c.value, table.c.is_nan)
        with engine.connect() as connection:
            for start in range(0, len(run_ids), 500):  # bound the parameters of one statement
                chunk = run_ids[start : start + 500]
                query = sqlalchemy.select(*columns).where(table.c.key == key, table.c.run_uuid.in_(chunk))
                for run_id, step, value, is_nan in connection.execute(query):
                    points[run_id].append((step, math.nan if is_nan else value))
    found = {}
    for run_id, logged in points.items():
        ordered = sorted(logged)
        found[run_id] = (np.array([s for s, _ in ordered], dtype=np.int64), np.array([v for _, v in ordered]))
    return found
