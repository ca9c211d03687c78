"""The run lifecycle: interrupts held during store calls, the state machine, and the bulk writes to MLflow's
SQL store, which must read back through MLflow's public API exactly as MLflow's own client writes."""

import errno
import math
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from types import SimpleNamespace

import numpy as np
import pytest
from mlflow.entities import Metric, RunStatus
from mlflow.tracking import MlflowClient

from src.tracking.connection import open_experiment
from src.tracking.interrupts import interrupts_held
from src.tracking.provenance import PROJECT_ROOT as ROOT
from src.tracking.provenance import contexts_not_here
from src.tracking.run_schema import RunKind, Tag, runs_filter
from src.tracking.runs import Record, Tracker
from src.tracking.sqlstore import NewRun, end_runs, metric_curves, running_children, time_ordered_ids


def busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


@pytest.fixture
def sigterm_log():
    """SIGTERM's handler notes where the program was when it ran."""
    where = {"now": "before", "ran": []}
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: where["ran"].append(where["now"]))
    yield where
    signal.signal(signal.SIGTERM, previous)


def test_interrupt_waits_for_the_held_block_while_another_thread_runs(sigterm_log):
    """The cause of the rare FAILED job run: the old hold masked the signal in this thread only, another thread
    (MLflow starts some) took it, and Python ran the handler here anyway, inside a store transaction."""
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        with interrupts_held():
            sigterm_log["now"] = "inside"
            signal.pthread_kill(other.ident, signal.SIGTERM)  # the kernel may hand a signal to any thread
            busy(0.2)  # Python code runs on; a handler would have run by now
            sigterm_log["now"] = "after"
        busy(0.05)
    finally:
        stop.set()
        other.join()
    assert sigterm_log["ran"] == ["after"]


def test_nested_holds_deliver_once_after_the_outer_block(sigterm_log):
    with interrupts_held():
        with interrupts_held():
            sigterm_log["now"] = "inner"
            os.kill(os.getpid(), signal.SIGTERM)
            busy(0.05)
            sigterm_log["now"] = "outer"
        busy(0.05)
        sigterm_log["now"] = "after"
    busy(0.05)
    assert sigterm_log["ran"] == ["after"]


def curves_record(nan_at: int | None = None) -> Record:
    """Metrics (a NaN among them, an inf), curves (a NaN, an inf, an all-NaN one: not logged) and an artifact."""
    now = int(time.time() * 1000)
    values = [float(v) for v in range(1, 6)]
    if nan_at is not None:
        values[nan_at] = math.nan
    metrics = [Metric("episode_return", v, now, step) for step, v in enumerate(values, start=1)]
    metrics += [Metric("loss", math.inf, now, 1), Metric("convergence_stability", 0.9, now, 0)]
    curves = {"mean_max_q": np.array([0.5, math.inf, 2.0, math.nan]), "epsilon": np.array([math.nan])}
    curves["grad_steps"] = np.arange(3)
    return Record(metrics=metrics, tags={"extra": "yes"}, curves=curves, artifacts={"config.yaml": "a: 1\n"})


def run_view(client, run_id: str) -> dict:
    run = client.get_run(run_id)
    tags = {k: v for k, v in run.data.tags.items()}
    keys = ("episode_return", "loss", "mean_max_q", "epsilon", "grad_steps")
    history = {k: sorted((m.step, m.timestamp, m.value) for m in client.get_metric_history(run_id, k)) for k in keys}
    artifacts = {a.path for a in client.list_artifacts(run_id)}
    return {
        "status": run.info.status,
        "name": run.info.run_name,
        "lifecycle": run.info.lifecycle_stage,
        "user": run.info.user_id,
        "artifacts": run.info.artifact_uri.endswith(f"{run_id}/artifacts"),
        "ended": run.info.end_time is not None and run.info.end_time >= run.info.start_time,
        "tags": tags,
        "params": run.data.params,
        "metrics": run.data.metrics,
        "history": {k: [(s, t, "nan" if math.isnan(v) else v) for s, t, v in h] for k, h in history.items()},
        "artifacts_logged": artifacts,
    }


@pytest.mark.parametrize("store", ["sqlite", pytest.param("postgres", marks=pytest.mark.slow)])
@pytest.mark.parametrize("nan_at", [None, 2])
def test_bulk_writes_read_back_as_mlflows_own(request, tracking_uri, nan_at, store):
    uri = request.getfixturevalue("postgres_url")("mlflow") if store == "postgres" else tracking_uri
    bulk, plain = Tracker(uri, "x"), Tracker(uri, "x")
    plain.bulk = False  # MLflow's client: create_run, log_batch, set_terminated
    assert bulk.bulk
    new = NewRun("job-a", {Tag.KIND: RunKind.JOB, Tag.SEED: "3"}, {"agent.lr": "0.001", "seed": "3"})
    (a,) = bulk.open([new])
    (b,) = plain.open([new])
    assert run_view(bulk.client, a)["status"] == "RUNNING"
    record = curves_record(nan_at)
    bulk.finish({a: record})
    plain.finish({b: record})
    view, through_client = run_view(bulk.client, a), run_view(plain.client, b)
    assert through_client["tags"].pop(Tag.CREATE_KEY)  # the client's create carries its key (a lost reply)
    assert view == through_client
    assert view["history"]["mean_max_q"] == [(1, record.logged_at, 0.5), (3, record.logged_at, 2.0)]
    assert view["history"]["epsilon"] == [] and "epsilon" not in view["metrics"]
    assert view["metrics"]["grad_steps"] == 2.0 and view["artifacts_logged"] == {"config.yaml"}
    found = bulk.client.search_runs([bulk.experiment_id], runs_filter(RunKind.JOB, status="FINISHED", seed="3"))
    assert {r.info.run_id for r in found} == {a, b}
    for key in ("episode_return", "loss"):  # read back in bulk exactly as MLflow's history (NaN; inf as it stores it)
        curves = metric_curves(bulk.client, [a, b], key)
        for run_id in (a, b):
            history = sorted(bulk.client.get_metric_history(run_id, key), key=lambda m: m.step)
            np.testing.assert_array_equal(curves[run_id], [m.value for m in history])


def test_only_open_runs_end_and_an_interrupt_kills_the_open_ones(tracking_uri):
    tracker = Tracker(tracking_uri, "x")
    done, left = tracker.open([NewRun(n, {Tag.KIND: RunKind.JOB}, {}) for n in ("done", "left")])
    with pytest.raises(KeyboardInterrupt), tracker.ending_open_runs():
        tracker.finish({done: Record()})
        raise KeyboardInterrupt
    statuses = {i: tracker.client.get_run(i).info.status for i in (done, left)}
    assert statuses == {done: "FINISHED", left: "KILLED"}
    with pytest.raises(ValueError, match="not open"):
        tracker.fail([done])
    assert tracker.client.get_run(done).info.status == "FINISHED"


def test_an_error_fails_the_open_runs(tracking_uri):
    tracker = Tracker(tracking_uri, "x")
    (run,) = tracker.open([NewRun("r", {Tag.KIND: RunKind.JOB}, {})])
    with pytest.raises(RuntimeError), tracker.ending_open_runs():
        raise RuntimeError("boom")
    assert tracker.client.get_run(run).info.status == "FAILED" and not tracker.open_runs


def test_reopened_run_is_updated_through_the_client(tracking_uri):
    tracker = Tracker(tracking_uri, "x")
    (run,) = tracker.open([NewRun("setup", {Tag.KIND: RunKind.SETUP}, {"a": "1"})])
    tracker.finish({run: Record(metrics=[Metric("m", 1.0, 0, 0)])})
    tracker.reopen(run)
    tracker.finish({run: Record(metrics=[Metric("m", 2.0, 1, 0)])})
    got = tracker.client.get_run(run)
    assert got.info.status == "FINISHED" and got.data.metrics["m"] == 2.0


def test_no_password_reaches_a_run(tracking_uri):
    secret = "postgresql://ddqn:s3cret@db.example:5432/optuna"
    tracker = Tracker(tracking_uri, "x")
    (run,) = tracker.open(
        [
            NewRun(
                f"storage={secret}", {Tag.OVERRIDES: f"hydra.sweeper.storage={secret}"}, {"mlflow.tracking_uri": secret}
            )
        ]
    )
    got = tracker.client.get_run(run)
    logged = [got.info.run_name, *got.data.tags.values(), *got.data.params.values()]
    assert not [v for v in logged if "s3cret" in v]
    assert got.data.params["mlflow.tracking_uri"] == "postgresql://ddqn:***@db.example:5432/optuna"


def test_an_experiment_made_elsewhere_is_tagged_for_the_ui(tracking_uri):
    plain = MlflowClient(tracking_uri)
    made = plain.create_experiment("made-by-mlflow")  # no kind: MLflow's UI would open it as GenAI
    client, experiment_id = open_experiment(tracking_uri, "made-by-mlflow")
    assert experiment_id == made
    assert client.get_experiment(made).tags["mlflow.experimentKind"] == "custom_model_development"


@pytest.mark.parametrize("bulk", [True, False])
def test_runs_are_listed_in_the_order_opened(tracking_uri, bulk):
    """MLflow's runs table lists runs newest first, 100 at a time: the runs of one call start a millisecond apart,
    the first latest, so that one parent's children opened together load together, in order."""
    tracker = Tracker(tracking_uri, "x")
    tracker.bulk = bulk
    runs = [NewRun(p + name, {Tag.KIND: RunKind.JOB, Tag.PARENT: p}, {}) for p in "pq" for name in "cab"]
    opened = tracker.open(runs)
    listed = tracker.client.search_runs([tracker.experiment_id], order_by=["attributes.start_time DESC"])
    assert [r.info.run_name for r in listed] == ["pc", "pa", "pb", "qc", "qa", "qb"]
    starts = [tracker.client.get_run(i).info.start_time for i in opened]
    assert [starts[0] - start for start in starts] == list(range(6))


def test_runs_ended_in_bulk_read_back_as_ended_through_the_client(tracking_uri):
    """``end_runs`` ends the RUNNING runs given, its tags replacing theirs, as ``set_tag`` and ``set_terminated``
    would; a finished run is left as it is, and a second call changes nothing. ``running_children`` finds the
    RUNNING children of the parents given, not their grandchildren."""
    tracker = Tracker(tracking_uri, "x")
    (parent,) = tracker.open([NewRun("p", {Tag.KIND: RunKind.SETUP}, {})])
    a, b, c = tracker.open([NewRun(n, {Tag.KIND: RunKind.JOB, Tag.PARENT: parent}, {}) for n in "abc"])
    (grandchild,) = tracker.open([NewRun("g", {Tag.KIND: RunKind.JOB, Tag.PARENT: a}, {})])
    tracker.client.set_tag(a, Tag.END_REASON, "old")
    tracker.finish({c: Record()})
    assert sorted(running_children(tracker.client, [parent])) == sorted([a, b])
    for _ in range(2):
        end_runs(tracker.client, [a, b, c], RunStatus.FAILED, 1234, {Tag.END_REASON: "new"})
    runs = {i: tracker.client.get_run(i) for i in (a, b, c, grandchild)}
    assert [(runs[i].info.status, runs[i].info.end_time) for i in (a, b)] == [("FAILED", 1234)] * 2
    assert runs[a].data.tags[Tag.END_REASON] == runs[b].data.tags[Tag.END_REASON] == "new"
    assert runs[c].info.status == "FINISHED" and Tag.END_REASON not in runs[c].data.tags
    assert runs[grandchild].info.status == "RUNNING"
    assert running_children(tracker.client, [parent]) == []


def test_bulk_run_ids_sort_by_creation():
    """Version 7 UUIDs, 32 hex digits as MLflow's ids, in the order made; unique."""
    first, second = time_ordered_ids(3000), time_ordered_ids(5)
    assert first == sorted(first) and len(set(first + second)) == 3005
    for run_id in first[:3] + second:
        parsed = uuid.UUID(hex=run_id)
        assert len(run_id) == 32 and parsed.version == 7 and parsed.variant == uuid.RFC_4122


@pytest.mark.parametrize("free, named", [(1000, True), (10 * 2**30, False)])
def test_torch_writers_runtime_error_on_a_full_disk_names_the_folder(tmp_path, monkeypatch, free, named):
    """torch.save's zip writer raises RuntimeError, not OSError, when the disk fills: read as a full disk where the
    folder's filesystem has no room left, and raised as it is otherwise."""
    from src.tracking import runs

    monkeypatch.setattr(runs.shutil, "disk_usage", lambda path: SimpleNamespace(free=free))
    error = RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 1600 vs 1488")
    with pytest.raises(OSError if named else RuntimeError) as raised:
        with runs._artifact_writes((tmp_path / "gone" / "artifacts").as_uri()):
            raise error
    if named:
        assert raised.value.errno == errno.ENOSPC and f"no space left for the run's artifacts in {tmp_path}" in str(
            raised.value
        )
    else:
        assert raised.value is error


def test_the_patience_is_a_config_key_whose_default_is_the_environment_variable(monkeypatch):
    """``mlflow.server_patience`` (default ``$DDQN_STABILITY_SERVER_PATIENCE``, else 300) is how long a call waits
    for an unreachable store; the message names the key. A rerun that only waits longer resumes the same sweep."""
    from omegaconf import OmegaConf

    from src.tracking import retries
    from src.tracking.connection import store_uri
    from src.tracking.sweep_runs import sweep_id_of

    monkeypatch.setattr(retries, "_patience", [])
    monkeypatch.setattr(retries, "_given_up", threading.Event())
    monkeypatch.setenv(retries.PATIENCE, "7")
    assert retries.patience() == 7
    store = OmegaConf.create({"tracking_uri": "sqlite:////tmp/x.db", "server_patience": 0})
    assert store_uri(store) == "sqlite:////tmp/x.db" and retries.patience() == 0

    def refused():
        raise ConnectionError("Connection refused")

    with pytest.raises(retries.TrackingUnreachable, match=r"patience: mlflow.server_patience=0\)"):
        retries.retry(refused)
    with pytest.raises(ValueError, match="at least 0"):
        retries.set_patience(-1)

    def command(*overrides: str) -> object:
        return OmegaConf.create({"hydra": {"overrides": {"task": list(overrides)}, "sweeper": {}},
                                 "mlflow": {"experiment": "e"}})  # fmt: skip

    assert sweep_id_of(command("seed=1", "mlflow.server_patience=900")) == sweep_id_of(command("seed=1"))
    assert sweep_id_of(command("seed=2")) != sweep_id_of(command("seed=1"))


def test_a_runs_standard_tags_are_mlflows_own_without_loading_ipython():
    """``system_tags`` skips MLflow's notebook and Databricks contexts outside them: the tags are those MLflow's
    full ``resolve_tags`` gives, and IPython stays unloaded (a fresh process: pytest's may have loaded it). This fails
    if MLflow renames those contexts or adds one that imports IPython."""
    script = (
        "import sys\n"
        "from mlflow.tracking.context.registry import resolve_tags\n"
        "from src.tracking.provenance import system_tags\n"
        "ours = {k: v for k, v in system_tags().items() if k != 'mlflow.source.git.commit'}\n"
        "loaded = 'IPython' in sys.modules\n"
        "theirs = {k: v for k, v in resolve_tags().items() if k != 'mlflow.source.git.commit'}\n"
        "assert not loaded, 'IPython was loaded'\n"
        "assert ours == theirs, (ours, theirs)\n"
        "assert 'IPython' in sys.modules  # MLflow's own check loads it: the skipping is what saves it\n"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


def test_in_a_notebook_no_run_context_is_skipped(monkeypatch):
    monkeypatch.setitem(sys.modules, "IPython", sys.modules.get("IPython", SimpleNamespace()))
    assert contexts_not_here() == []
    monkeypatch.delitem(sys.modules, "IPython")
    monkeypatch.setenv("DATABRICKS_RUNTIME_VERSION", "15.4")
    assert contexts_not_here() == []
