"""A store call whose reply is lost after the store applied it is retried: the retry must find the first call's
result, not fail on it or apply it twice."""

import http.client
import http.server
import threading
import urllib.parse
import warnings
from collections import Counter
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import optuna
import pytest

from hydra_plugins.ddqn_stability._optuna import OptunaStudySweeper, _ask
from hydra_plugins.ddqn_stability._study_storage import ASK_DUPLICATE, ASK_KEY, RETRIED, StudyStorage
from tests.conftest import until


def _sweeper() -> OptunaStudySweeper:
    return OptunaStudySweeper(
        SimpleNamespace(seeds_per_trial=2, storage="sqlite:///unused.db", confirm=SimpleNamespace(enabled=False))
    )


def _lose_first_reply(monkeypatch: pytest.MonkeyPatch, owner: object, name: str) -> list[str]:
    """``owner.name`` applies its first call, then raises what psycopg (or the REST client) raises on a lost reply."""
    call, calls = getattr(owner, name), []

    def lossy(*args, **kwargs):
        calls.append(name)
        result = call(*args, **kwargs)
        if len(calls) == 1:
            raise ConnectionError("server closed the connection unexpectedly")
        return result

    monkeypatch.setattr(owner, name, lossy)
    return calls


@pytest.mark.parametrize("state", [None, optuna.trial.TrialState.FAIL, optuna.trial.TrialState.PRUNED])
def test_a_tell_retried_after_its_reply_was_lost_stores_the_outcome_once(tmp_path, monkeypatch, state):
    storage = StudyStorage(f"sqlite:///{tmp_path / 'study.db'}")
    study = optuna.create_study(storage=storage, directions=["maximize", "minimize"])
    trial = study.ask()
    calls = _lose_first_reply(monkeypatch, optuna.storages.RDBStorage, "set_trial_state_values")
    values = [0.5, 0.25] if state is None else None
    assert _sweeper()._tell(study, trial, values, state=state)
    (stored,) = study.get_trials()
    assert len(calls) == 2  # retried, and the retry found the first tell's outcome
    assert stored.state == (state or optuna.trial.TrialState.COMPLETE)
    assert stored.values == values


def test_every_call_a_study_makes_on_its_storage_is_retried():
    """A study calls its storage through Optuna's ``_CachedStorage``, which calls private methods of the backend;
    Optuna's stale-trial check calls it directly. If Optuna calls a method not retried here, this fails."""
    import inspect
    import re

    from optuna.storages import _cached_storage, _heartbeat

    called = set(re.findall(r"self\._backend\.(\w+)\(", inspect.getsource(_cached_storage)))
    called |= set(re.findall(r"storage\.(\w+)\(", inspect.getsource(_heartbeat.fail_stale_trials)))
    handled = {*RETRIED, "_create_new_trial", "_set_trial_param", "get_heartbeat_interval",
               "get_heartbeat_stale_trial_callback"}  # fmt: skip
    assert {"_create_new_trial", "_get_trials", "_set_trial_param"} <= called
    assert called <= handled, called - handled


def test_a_study_waits_out_a_database_restart_in_any_call(tmp_path, monkeypatch):
    """The database drops its connections (a restart) as the study reads its best trial, a call outside any ask or
    tell: the read waits and returns, instead of ending the worker."""
    study, _ = _keyed_study(tmp_path)
    study.tell(study.ask(), 0.5)
    best, calls = optuna.storages.RDBStorage._get_best_trial_id, []

    def restarting(self, study_id, direction):
        calls.append(study_id)
        if len(calls) == 1:
            raise ConnectionError("terminating connection due to administrator command")
        return best(self, study_id, direction)

    monkeypatch.setattr(optuna.storages.RDBStorage, "_get_best_trial_id", restarting)
    assert study.best_value == 0.5 and len(calls) == 2


def test_a_param_set_again_after_a_lost_reply_is_stored_once(tmp_path, monkeypatch):
    study, storage = _keyed_study(tmp_path)
    calls = _lose_first_reply(monkeypatch, optuna.storages.RDBStorage, "_set_trial_param")
    trial = _ask(study, {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}, storage)
    assert len(calls) == 1  # the retry found the param stored and set nothing
    (stored,) = study.get_trials()
    assert stored.params == trial.params and set(stored.params) == {"x"}


def test_a_trial_failed_as_stale_meanwhile_keeps_its_fail_and_the_tell_reports_it(tmp_path):
    """Another worker failed the trial (its heartbeat lapsed while this one could not reach the database): the late
    tell returns False, so that this worker drops its result instead of crashing or overwriting the FAIL."""
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'study.db'}")
    trial = study.ask()
    study.tell(trial.number, state=optuna.trial.TrialState.FAIL)  # what the stale-trial check does
    assert not _sweeper()._tell(study, trial, [1.0])
    assert study.get_trials()[0].state == optuna.trial.TrialState.FAIL


def test_a_trial_that_holds_another_outcome_is_an_error(tmp_path):
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'study.db'}")
    trial = study.ask()
    study.tell(trial, 2.0)
    with pytest.raises(RuntimeError, match="holds another outcome"):
        _sweeper()._tell(study, trial, [1.0])


def _keyed_study(tmp_path) -> tuple[optuna.Study, StudyStorage]:
    storage = StudyStorage(f"sqlite:///{tmp_path / 'study.db'}")
    return optuna.create_study(storage=storage), storage


def test_an_ask_retried_after_its_reply_was_lost_makes_one_trial(tmp_path, monkeypatch):
    """The database made the trial, then the connection dropped before the reply: the retried ask finds it. (The
    study's storage calls the private ``_create_new_trial``; if Optuna stops calling it, this fails.)"""
    study, storage = _keyed_study(tmp_path)
    create, calls = optuna.storages.RDBStorage._create_new_trial, []

    def lossy(self, study_id, template_trial=None):
        calls.append(create(self, study_id, template_trial))
        if len(calls) == 1:
            raise ConnectionError("server closed the connection unexpectedly")
        return calls[-1]

    monkeypatch.setattr(optuna.storages.RDBStorage, "_create_new_trial", lossy)
    space = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
    trial = _ask(study, space, storage)
    assert len(calls) == 1  # the retry found the first create's trial and made none
    (stored,) = study.get_trials()
    assert stored.number == trial.number and stored.params == trial.params and ASK_KEY in stored.system_attrs
    assert storage.ask_key is None
    assert _ask(study, space, storage).number == trial.number + 1  # the next ask has a key of its own


def test_a_create_that_made_its_trial_twice_keeps_the_first_and_fails_the_other(tmp_path, monkeypatch):
    """Optuna retries a create inside ``create_new_trial``: if the first attempt's reply was lost, the key's second
    trial is failed at once, marked as the first's duplicate, and the ask goes on with the first."""
    study, storage = _keyed_study(tmp_path)
    create = optuna.storages.RDBStorage._create_new_trial

    def twice(self, study_id, template_trial=None):
        create(self, study_id, template_trial)
        return create(self, study_id, template_trial)

    monkeypatch.setattr(optuna.storages.RDBStorage, "_create_new_trial", twice)
    trial = _ask(study, {}, storage)
    first, second = study.get_trials()
    assert trial.number == first.number and first.state == optuna.trial.TrialState.RUNNING
    assert second.state == optuna.trial.TrialState.FAIL and second.system_attrs[ASK_DUPLICATE] == first.number
    assert not second.params and not second.user_attrs


def test_a_trial_whose_worker_died_while_asking_goes_stale_and_is_retried(tmp_path):
    """The worker was killed after the ask made its trial and before its batch's heartbeats began: the trial beat
    once as it was made, so Optuna's stale check fails it once the grace period has passed, and queues it again."""
    with warnings.catch_warnings():  # heartbeats are experimental in Optuna 5
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retry_stale = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1)
        storage = StudyStorage(f"sqlite:///{tmp_path / 'study.db'}", heartbeat_interval=1, grace_period=1,
                               heartbeat_stale_trial_callback=retry_stale)  # fmt: skip
        study = optuna.create_study(storage=storage)
        orphan = _ask(study, {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}, storage)  # then no beat

        def failed() -> bool:
            optuna.storages.fail_stale_trials(study)
            return study.get_trials(deepcopy=False)[0].state == optuna.trial.TrialState.FAIL

        assert until(failed, "the orphan goes stale", seconds=30)
    (dead, queued) = study.get_trials()
    assert dead.number == orphan.number and queued.state == optuna.trial.TrialState.WAITING
    assert queued.params == dead.params


@pytest.mark.parametrize("bulk", [True, False], ids=["database", "client"])
def test_runs_created_again_after_a_lost_reply_exist_once(tmp_path, monkeypatch, bulk):
    """The store made the runs, then the reply was lost. On a database (one transaction) the retry finds the ids it
    fixed before the first call; through the client (a tracking server) each run's key tag finds it."""
    from mlflow.tracking import MlflowClient

    from src.tracking import sqlstore
    from src.tracking.run_schema import Tag
    from src.tracking.runs import Tracker
    from src.tracking.sqlstore import NewRun

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = Tracker(uri, "lost")
    tracker.bulk = bulk  # through the client: the calls a tracking server gets
    if bulk:
        calls = _lose_first_reply(monkeypatch, sqlstore, "create_runs")
    else:
        calls = _lose_first_reply(monkeypatch, tracker.client, "create_run")
    runs = [NewRun(f"run{k}", {Tag.KIND: "job"}, {"seed": str(k)}) for k in range(3)]
    ids = tracker.open(runs)
    assert len(calls) == (2 if bulk else 3)  # the first call's reply was lost; the retry found its runs
    stored = MlflowClient(uri).search_runs([tracker.experiment_id])
    assert sorted(r.info.run_id for r in stored) == sorted(ids) and len(stored) == 3
    assert sorted(r.data.params["seed"] for r in stored) == ["0", "1", "2"]
    assert all((Tag.CREATE_KEY in r.data.tags) != bulk for r in stored)


def test_runs_of_ids_another_process_made_are_refused_not_taken(tmp_path):
    from src.tracking import sqlstore
    from src.tracking.run_schema import Tag
    from src.tracking.runs import Tracker
    from src.tracking.sqlstore import NewRun

    tracker = Tracker(f"sqlite:///{tmp_path / 'mlflow.db'}", "ids")
    run = NewRun("run", {Tag.KIND: "job"}, {})
    (made,) = tracker.open([run])
    with pytest.raises(sqlstore.RunExists):
        Tracker(f"sqlite:///{tmp_path / 'mlflow.db'}", "ids").open([run], ids=[made])


def test_runs_ended_again_after_a_lost_reply_hold_their_metrics_once(tmp_path, monkeypatch):
    """The database applied the transaction that logs the curves and ends the runs, then the reply was lost: the
    retry finds them ended at the same time with the same status, and adds no metric row."""
    from mlflow.tracking import MlflowClient

    from src.tracking import sqlstore
    from src.tracking.run_schema import Tag
    from src.tracking.runs import Record, Tracker
    from src.tracking.sqlstore import NewRun

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracker = Tracker(uri, "lost")
    ids = tracker.open([NewRun(f"run{k}", {Tag.KIND: "job"}, {}) for k in range(2)])
    calls = _lose_first_reply(monkeypatch, sqlstore, "finish_runs")
    curve = np.array([1.0, 2.0, 3.0])
    tracker.finish({i: Record(curves={"episode_return": curve}, logged_at=5) for i in ids})
    assert len(calls) == 2
    client = MlflowClient(uri)
    for run_id in ids:
        assert [m.value for m in client.get_metric_history(run_id, "episode_return")] == [1.0, 2.0, 3.0]
        assert client.get_run(run_id).info.status == "FINISHED"


class DroppingProxy:
    """A loopback HTTP proxy to ``upstream``: it forwards each request and passes the reply back, except the first
    reply to a request that ``drops(path, body)`` picks, each kind once: that one the upstream server applies, and
    then the proxy closes the client's connection without an answer (a reply lost on the way back)."""

    def __init__(self, upstream: str, drops: dict[str, Callable[[str, bytes], bool]]) -> None:
        self.upstream = urllib.parse.urlsplit(upstream)
        self.drops, self.dropped = drops, list[str]()
        self.lock = threading.Lock()
        proxy = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def forward(self) -> None:
                proxy.forward(self)

            do_GET = do_POST = do_PUT = do_PATCH = do_DELETE = forward

            def log_message(self, *args: object) -> None:  # quiet
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def forward(self, handler: http.server.BaseHTTPRequestHandler) -> None:
        body = handler.rfile.read(int(handler.headers.get("Content-Length") or 0))
        upstream = http.client.HTTPConnection(self.upstream.hostname, self.upstream.port, timeout=120)
        headers = {k: v for k, v in handler.headers.items() if k.lower() not in ("host", "connection")}
        upstream.request(handler.command, handler.path, body, headers)
        reply = upstream.getresponse()
        content = reply.read()
        upstream.close()
        path = urllib.parse.urlsplit(handler.path).path
        with self.lock:
            drop = next((k for k, picks in self.drops.items() if k not in self.dropped and picks(path, body)), None)
            if drop is not None:
                self.dropped.append(drop)
        if drop is not None:  # applied upstream; the client never hears of it
            handler.close_connection = True
            return
        handler.send_response(reply.status)
        for key, value in reply.getheaders():
            if key.lower() not in ("transfer-encoding", "connection", "content-length", "server", "date"):
                handler.send_header(key, value)
        handler.send_header("Content-Length", str(len(content)))
        handler.end_headers()
        handler.wfile.write(content)

    def __enter__(self) -> "DroppingProxy":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.mark.slow
def test_a_sweep_whose_replies_are_dropped_on_the_wire_records_each_run_and_row_once(tmp_path):
    """A grid through a proxy to a tracking server that drops the reply to the first run create and to the first
    metric batch (after the server applied them): the sweep carries on, and the store holds each run once and each
    curve's rows once."""
    from mlflow.tracking import MlflowClient

    from tests.conftest import mlflow_server
    from tests.test_sweep import multirun

    drops = {
        "create": lambda path, body: path.endswith("/runs/create"),
        "metrics": lambda path, body: path.endswith("/runs/log-batch") and b"episode_return" in body,
    }
    with mlflow_server(tmp_path) as server, DroppingProxy(server.url, drops) as proxy:
        output = multirun(tmp_path, proxy.url)
        assert sorted(proxy.dropped) == ["create", "metrics"], output[-3000:]
        client = MlflowClient(server.url)  # straight to the server
        runs = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id], max_results=100)
        kinds = Counter((r.data.tags["run_kind"], r.info.status) for r in runs)
        assert kinds == {("sweep", "FINISHED"): 1, ("setup", "FINISHED"): 4, ("job", "FINISHED"): 12}, kinds
        for run in (r for r in runs if r.data.tags["run_kind"] == "job"):
            history = client.get_metric_history(run.info.run_id, "episode_return")
            assert sorted(m.step for m in history) == [1, 2, 3, 4], run.info.run_name  # episodes 1-4, once each
