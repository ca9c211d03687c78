"""Randomized kills: a grid, and separately a two-worker Optuna study, on sqlite and on PostgreSQL behind a tracking
server, SIGKILLed at seeded random moments: the driver, one of its training workers, or the tracking server. Each
kill is followed by a rerun of the same command. After the final rerun the store must equal an undisturbed run's:
every job FINISHED once with the same curve bit for bit, no run RUNNING, no run made twice, the same report, and a
study whose COMPLETE trials each have exactly one FINISHED trial run.

CI runs ``KILLS`` (2) kills per configuration; ``DDQN_STABILITY_KILLS=10 pytest -s -m slow tests/test_kills.py`` runs
the count that docs/scaling.md reports. Every process runs on 127.0.0.1, and every wait is bounded."""

import os
import random
import signal
import subprocess
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import optuna
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from tests.conftest import Server, mlflow_server
from tests.test_faults import outcome, sweep_process
from tests.test_optuna import finish, study_process

pytestmark = pytest.mark.slow
KILLS = int(os.environ.get("DDQN_STABILITY_KILLS", "2"))
# 12 jobs in 6 parts of 2 agents on 2 worker processes: a kill can land in start-up, training, recording or the report
GRID_SLOW = ["train.episodes=120", "hydra.launcher.population_size=2", "hydra.launcher.workers=2"]
STUDY = ["hydra.sweeper.n_trials=2", "hydra.sweeper.trials_per_batch=1", "hydra.sweeper.heartbeat_interval=1",
         "hydra.sweeper.grace_period=3", "hydra/sweeper/pruner=none", "hydra.sweeper.confirm.enabled=false",
         "train.episodes=100"]  # fmt: skip


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (the driver's training workers), from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(stat.parent.name))
        except (OSError, IndexError, ValueError):  # gone meanwhile
            continue
    return found


@dataclass
class Killer:
    """Seeded random kills: at a random moment of a process's life, a random one of what is there to kill: the
    driver (SIGKILL); a training worker, if one runs then (SIGKILL); the tracking server, if there is one (SIGKILL,
    then started again); the database, if it is PostgreSQL (a fast restart, its connections cut). Then what each
    must give: a dead worker makes the driver exit by itself (never hang); through a server or database that comes
    back, the driver carries on and finishes. What it did is kept for the test's report."""

    rng: random.Random
    span: float  # seconds an undisturbed run takes: kills land uniformly within it
    server: Server | None = None
    restart_database: Callable[[], None] | None = None
    done: list[tuple[str, float, bool]] = field(default_factory=list)  # (victim, at s, the process had ended)
    recovery: float = 0.0  # seconds the final rerun took

    def summary(self, configuration: str) -> str:
        """What the test measured, for docs/scaling.md."""
        landed = Counter(victim for victim, _, ended in self.done if not ended)
        return (
            f"{configuration}: {len(self.done)} kills, {sum(landed.values())} landed ({dict(landed)}), "
            f"{len(self.done)} reruns then the final one in {self.recovery:.1f} s (undisturbed {self.span:.1f} s)"
        )

    def strike(self, process: subprocess.Popen) -> None:
        """Kill something at a random moment, then wait for the process to end (bounded) and check how it did."""
        at = self.rng.uniform(0.05, 1.0) * self.span
        victims = [
            "driver",
            "worker",
            *(["server"] if self.server else []),
            *(["database"] if self.restart_database else []),
        ]
        victim = self.rng.choice(victims)
        try:
            process.wait(timeout=at)  # the process ending first is an event too: then nothing is killed
            self.done.append((victim, at, True))
            output = finish(process)
            assert process.returncode == 0, f"undisturbed after {self.done}:\n{output[-3000:]}"
            return
        except subprocess.TimeoutExpired:
            pass
        workers = children(process.pid)
        while victim == "worker" and not workers:  # start-up, or between parts: at the next worker's start
            try:
                process.wait(timeout=0.05)
                self.done.append((victim, at, True))
                output = finish(process)
                assert process.returncode == 0, f"undisturbed after {self.done}:\n{output[-3000:]}"
                return
            except subprocess.TimeoutExpired:
                workers = children(process.pid)
        self.done.append((victim, at, False))
        if victim == "driver":
            os.kill(process.pid, signal.SIGKILL)
        elif victim == "worker":
            os.kill(self.rng.choice(workers), signal.SIGKILL)
        elif victim == "server":
            assert self.server is not None
            self.server.stop(first=signal.SIGKILL)
            self.server.start()
        else:
            assert self.restart_database is not None
            self.restart_database()
        try:
            output = finish(process, seconds=240)
        except subprocess.TimeoutExpired:  # finish has killed it
            pytest.fail(f"the driver hung for 240 s after the {victim} was killed; kills {self.done}")
        # A killed worker ends the driver with "a worker process died: killed by SIGKILL" (exit 1), or not at all if
        # it had sent all it had; either way the driver ended by itself. Through a store that came back, it carried on.
        if victim in ("server", "database"):
            assert process.returncode == 0, f"{self.done}:\n{output[-3000:]}"


@dataclass(frozen=True)
class Reference:
    curves: dict  # (capacity, batch size, seed): the curve
    report: dict[str, bytes]  # report file: its bytes (runs.csv without its run ids)
    seconds: float  # the undisturbed run's wall time


def report_files(folder: Path) -> dict[str, bytes]:
    """The sweep's report files; runs.csv without its run_id column (run ids differ from store to store)."""
    files = {p.name: p.read_bytes() for p in sorted((folder / "report").iterdir())}
    files["runs.csv"] = pd.read_csv(folder / "report" / "runs.csv").drop(columns="run_id").to_csv().encode()
    return files


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Reference:
    folder = tmp_path_factory.mktemp("undisturbed")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    start = time.monotonic()
    process = sweep_process(folder, uri, "grid", *GRID_SLOW)
    output = finish(process)
    assert process.returncode == 0, output[-3000:]
    curves, _ = outcome(uri)
    assert len(curves) == 12
    return Reference(curves, report_files(folder / "grid"), time.monotonic() - start)


def assert_exact(uri: str, folder: Path, reference: Reference, kills: list) -> None:
    """The store after the final rerun equals the undisturbed one's (see the module docstring)."""
    curves, statuses = outcome(uri)  # asserts that no job FINISHED twice
    where = f"kills {kills}, runs {dict(statuses)}"
    assert curves == reference.curves, where
    assert statuses[("sweep", "FINISHED")] == 1 and statuses[("setup", "FINISHED")] == 4, where
    assert not [key for key in statuses if key[1] == "RUNNING"], where
    assert sum(n for (kind, _), n in statuses.items() if kind in ("sweep", "setup")) == 5, where  # none made twice
    assert report_files(folder) == reference.report, where


def run_with_kills(start: Callable[[], subprocess.Popen], killer: Killer) -> str:
    """``KILLS`` times: start the command and strike; then the final rerun, which must succeed."""
    for _ in range(KILLS):
        killer.strike(start())
    began = time.monotonic()
    process = start()
    output = finish(process)
    killer.recovery = time.monotonic() - began
    assert process.returncode == 0, f"kills {killer.done}:\n{output[-3000:]}"
    return output


def test_a_grid_on_sqlite_killed_at_random_equals_the_undisturbed_grid(tmp_path, reference):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    MlflowClient(uri).search_experiments()  # create the store first (MLflow's migrations race)
    killer = Killer(random.Random("grid-sqlite"), reference.seconds)
    run_with_kills(lambda: sweep_process(tmp_path, uri, "grid", *GRID_SLOW), killer)
    print(killer.summary("grid on sqlite"))
    assert_exact(uri, tmp_path / "grid", reference, killer.done)


def test_a_grid_on_a_server_and_postgres_killed_at_random_equals_the_undisturbed_grid(
    tmp_path, reference, postgres_url, postgres_server
):
    with mlflow_server(tmp_path, backend=postgres_url("mlflow")) as server:
        killer = Killer(random.Random("grid-server"), reference.seconds, server, postgres_server.restart)
        run_with_kills(lambda: sweep_process(tmp_path, server.url, "grid", *GRID_SLOW), killer)
        print(killer.summary("grid on a server and PostgreSQL"))
        assert_exact(server.url, tmp_path / "grid", reference, killer.done)


def assert_study_exact(storage: str, uri: str, told_by_finished: int, kills: list) -> None:
    """No trial RUNNING; each COMPLETE trial has exactly one FINISHED trial run (its ``mlflow_run_id``), and each
    FINISHED trial run is a COMPLETE trial's; every worker that ended well told its n_trials; no run RUNNING."""
    trials = optuna.load_study(study_name="stability", storage=storage).trials
    states = Counter(t.state.name for t in trials)
    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id], max_results=5000)
    kinds = Counter((r.data.tags["run_kind"], r.info.status) for r in runs)
    where = f"kills {kills}, trials {dict(states)}, runs {dict(kinds)}"
    assert states["RUNNING"] == 0 and states["WAITING"] == 0, where
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    finished = [r for r in runs if r.data.tags["run_kind"] == "trial" and r.info.status == "FINISHED"]
    assert sorted(t.user_attrs["mlflow_run_id"] for t in complete) == sorted(r.info.run_id for r in finished), where
    assert sorted(int(r.data.tags["trial_number"]) for r in finished) == sorted(t.number for t in complete), where
    assert len(complete) >= told_by_finished, where
    assert not [r for r in runs if r.info.status == "RUNNING"], where


def run_study_with_kills(tmp_path: Path, storage: str, uri: str, killer: Killer) -> None:
    """Two workers at once; each kill strikes one of them, which is then started again; at the end both finish."""
    overrides = [*STUDY, f"hydra.sweeper.storage={storage}"]
    start = {k: (lambda k=k: study_process(tmp_path, uri, f"worker{k}", *overrides)) for k in range(2)}
    workers = {k: start[k]() for k in range(2)}
    ended_well = 0  # the processes that exited 0: each told its n_trials COMPLETE
    for n in range(KILLS):
        k = n % 2
        killer.strike(workers[k])
        ended_well += workers[k].returncode == 0
        workers[k] = start[k]()  # the rerun
    began = time.monotonic()
    for process in workers.values():
        output = finish(process)
        assert process.returncode == 0, f"kills {killer.done}:\n{output[-3000:]}"
        ended_well += 1
    killer.recovery = time.monotonic() - began
    assert_study_exact(storage, uri, 2 * ended_well, killer.done)


@pytest.fixture(scope="module")
def study_seconds(tmp_path_factory: pytest.TempPathFactory) -> float:
    """How long one undisturbed study worker takes: kills land within it."""
    folder = tmp_path_factory.mktemp("study")
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    start = time.monotonic()
    process = study_process(folder, uri, "worker", *STUDY, f"hydra.sweeper.storage=sqlite:///{folder / 'optuna.db'}")
    output = finish(process)
    assert process.returncode == 0, output[-3000:]
    return time.monotonic() - start


def test_a_study_on_sqlite_killed_at_random_counts_every_trial_once(tmp_path, study_seconds):
    uri, storage = f"sqlite:///{tmp_path / 'mlflow.db'}", f"sqlite:///{tmp_path / 'optuna.db'}"
    MlflowClient(uri).search_experiments()  # both stores exist before the workers start (migrations race)
    optuna.create_study(study_name="other", storage=storage)
    killer = Killer(random.Random("study-sqlite"), study_seconds)
    run_study_with_kills(tmp_path, storage, uri, killer)
    print(killer.summary("study on sqlite"))


def test_a_study_on_postgres_killed_at_random_counts_every_trial_once(
    tmp_path, study_seconds, postgres_url, postgres_server
):
    storage = postgres_url("optuna")
    optuna.create_study(study_name="other", storage=storage)
    with mlflow_server(tmp_path, backend=postgres_url("mlflow")) as server:
        killer = Killer(random.Random("study-postgres"), study_seconds, server, postgres_server.restart)
        run_study_with_kills(tmp_path, storage, server.url, killer)
        print(killer.summary("study on PostgreSQL and a server"))
