"""A sweep run's driver holds it by a lease: a rerun on any host tells a dead driver from a live one, and ends what a
dead one left RUNNING, even after a cleanup that was itself killed."""

import os
import signal
import socket
import time
from collections import Counter

import pytest
from mlflow.tracking import MlflowClient

from src.tracking import sqlstore
from src.tracking.provenance import base_tags
from src.tracking.run_schema import RunKind, Tag
from src.tracking.runs import Tracker
from src.tracking.sqlstore import NewRun
from src.tracking.sweep_runs import Lease, driver_gone, driver_identity, end_dead_drivers
from tests.conftest import until
from tests.test_faults import sweep_process
from tests.test_sweep import multirun, runs_by_kind


class Killed(BaseException):
    """What a SIGKILL does to a cleanup: it stops, whatever the code around it catches."""


def _tree(uri: str, sweep_tags: dict[str, str]) -> tuple[str, list[str]]:
    """A sweep run with 2 setup runs of 3 job runs each, all RUNNING, as a killed driver leaves them."""
    tracker = Tracker(uri, "ddqn-stability")
    (sweep,) = tracker.open([NewRun("sweep", base_tags(RunKind.SWEEP, sweep_id="s") | sweep_tags, {})])
    child = {Tag.SWEEP_ID: "s", Tag.PARENT: sweep}
    setups = tracker.open([NewRun(f"setup-{k}", base_tags(RunKind.SETUP) | child, {}) for k in range(2)])
    jobs = [
        NewRun(f"job-{k}-{j}", base_tags(RunKind.JOB) | {Tag.SWEEP_ID: "s", Tag.PARENT: setup}, {})
        for k, setup in enumerate(setups)
        for j in range(3)
    ]
    return sweep, [*setups, *tracker.open(jobs)]


def _runs(uri: str) -> list:
    client = MlflowClient(uri)
    return client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id])


def _statuses(uri: str) -> Counter:
    return Counter(r.info.status for r in _runs(uri))


@pytest.mark.parametrize("bulk", [True, False])
def test_a_killed_cleanup_leaves_its_root_running_and_the_next_one_ends_the_rest(tracking_uri, monkeypatch, bulk):
    """The cleanup of a dead driver's runs is itself killed after its first writes (on a database store the 6 job
    runs, one transaction; through the client 3 runs): the sweep run, ended last, is still RUNNING, so the next
    cleanup finds the runs left through it and ends them."""
    sweep, _ = _tree(tracking_uri, {Tag.DRIVER: "elsewhere/1/2", Tag.LEASE: "0"})
    cleanup = Tracker(tracking_uri, "ddqn-stability")
    cleanup.bulk = bulk
    owner, name = (sqlstore, "end_runs") if bulk else (cleanup.client, "set_terminated")
    terminate, calls, limit = getattr(owner, name), [], 1 if bulk else 3

    def killed_after_limit(*args, **kwargs):
        if len(calls) == limit:
            raise Killed  # the process, stopped mid-cleanup
        calls.append(args)
        return terminate(*args, **kwargs)

    monkeypatch.setattr(owner, name, killed_after_limit)
    with pytest.raises(Killed):
        end_dead_drivers(cleanup, f"tags.{Tag.KIND} = 'sweep'")
    left = 3 if bulk else 6
    assert _statuses(tracking_uri) == Counter(RUNNING=left, FAILED=9 - left)
    assert {r.info.run_id for r in _runs(tracking_uri) if r.info.status == "RUNNING"} >= {sweep}
    monkeypatch.undo()  # the next process: its client ends runs (the trackers of one store share one client)
    rest = end_dead_drivers(Tracker(tracking_uri, "ddqn-stability"), f"tags.{Tag.KIND} = 'sweep'")
    assert len(rest) == left and rest[-1] == sweep  # the sweep run ended last
    assert _statuses(tracking_uri) == Counter(FAILED=9)
    reasons = {r.data.tags[Tag.END_REASON] for r in _runs(tracking_uri)}
    assert reasons == {"its driver elsewhere/1/2 exited without ending it (killed, or the tracking server was down)"}


@pytest.mark.parametrize(
    ("driver", "lease", "gone"),
    [
        ("mine", None, False),  # this process: alive
        ("dead here", None, True),  # a pid of this host that no longer runs
        ("elsewhere/1/2", "lapsed", True),  # another host, its lease past
        ("elsewhere/1/2", "held", False),  # another host, its lease still held
        ("elsewhere/1/2", None, False),  # another host, no lease: it may still run
    ],
)
def test_driver_gone_by_pid_on_this_host_and_by_lease_elsewhere(driver, lease, gone):
    host = socket.gethostname()
    identity = {"mine": driver_identity(), "dead here": f"{host}/{2**22 + 1}/123"}.get(driver, driver)
    tags = {Tag.DRIVER: identity}
    if lease is not None:
        tags[Tag.LEASE] = str(time.time() + (-1 if lease == "lapsed" else 600))
    assert driver_gone(tags) is gone


def test_a_lease_is_renewed_while_held_and_refuses_a_bad_length(tracking_uri):
    tracker = Tracker(tracking_uri, "ddqn-stability")
    (run_id,) = tracker.open([NewRun("sweep", base_tags(RunKind.SWEEP), {})])
    lease = Lease(tracker, run_id, seconds=0.3)
    lease.start()
    first = float(tracker.client.get_run(run_id).data.tags[Tag.LEASE])
    try:
        renewed = lambda: float(tracker.client.get_run(run_id).data.tags[Tag.LEASE]) > first  # noqa: E731
        assert until(renewed, "a renewal", seconds=30)
    finally:
        lease.stop()
    assert tracker.client.get_run(run_id).data.tags[Tag.DRIVER] == driver_identity()
    with pytest.raises(ValueError, match="mlflow.lease_seconds must be positive"):
        Lease(tracker, run_id, seconds=0)


def test_a_driver_elsewhere_that_holds_its_lease_keeps_its_runs(tracking_uri):
    _tree(tracking_uri, {Tag.DRIVER: "elsewhere/1/2", Tag.LEASE: str(time.time() + 600)})
    assert end_dead_drivers(Tracker(tracking_uri, "ddqn-stability"), f"tags.{Tag.KIND} = 'sweep'") == []
    assert _statuses(tracking_uri) == Counter(RUNNING=9)


@pytest.mark.slow
def test_a_dead_driver_on_another_host_leaves_no_run_running_after_the_rerun(tmp_path, tracking_uri):
    """A driver is SIGKILLed mid-grid; its sweep run is then made to look as if it ran on another host (a driver
    tag of another host: its pid cannot be checked here), its lease lapsed. The rerun ends everything it left
    RUNNING and resumes the sweep: every job FINISHED once, no run RUNNING."""
    slow = ["train.episodes=120", "hydra.launcher.population_size=2", "hydra.launcher.workers=1"]
    MlflowClient(tracking_uri).search_experiments()  # create the store first (MLflow's migrations race)
    process = sweep_process(tmp_path, tracking_uri, "killed", *slow)

    def jobs_finished() -> bool:
        found = MlflowClient(tracking_uri).get_experiment_by_name("ddqn-stability")
        return bool(found) and sum(r.info.status == "FINISHED" for r in runs_by_kind(tracking_uri).get("job", [])) >= 2

    until(jobs_finished, "2 jobs finished", process)
    os.killpg(process.pid, signal.SIGKILL)
    process.communicate(timeout=120)
    client = MlflowClient(tracking_uri)
    (dead,) = runs_by_kind(tracking_uri)["sweep"]
    assert dead.info.status == "RUNNING"
    client.set_tag(dead.info.run_id, Tag.DRIVER, "another-host/4242/99")
    client.set_tag(dead.info.run_id, Tag.LEASE, str(time.time() - 1))

    multirun(tmp_path, tracking_uri, *slow, name="again")
    kinds = runs_by_kind(tracking_uri)
    jobs = Counter(r.data.tags[Tag.CONFIG_HASH] for r in kinds["job"] if r.info.status == "FINISHED")
    assert len(jobs) == 12 and set(jobs.values()) == {1}
    statuses = Counter(r.info.status for runs in kinds.values() for r in runs)
    assert statuses["RUNNING"] == 0, statuses
    assert [r.info.status for r in kinds["sweep"]] == ["FINISHED"]  # the dead driver's sweep run, resumed
    assert client.get_run(dead.info.run_id).data.tags[Tag.END_REASON].startswith("its driver another-host/4242")
