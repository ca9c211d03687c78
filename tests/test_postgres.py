"""PostgreSQL as the Optuna storage and the MLflow backend: a real server (tests/conftest.py), two Optuna workers
on one study, and no password in any run, tag, param or log line."""

import os
import subprocess
import sys
import time
from collections import Counter

import optuna
import pytest
from mlflow.tracking import MlflowClient

from tests.conftest import POSTGRES_PASSWORD, until

pytestmark = pytest.mark.slow


def test_two_workers_on_postgres_record_no_password(tmp_path, postgres_url):
    storage, tracking = postgres_url("optuna"), postgres_url("mlflow")
    MlflowClient(tracking).search_experiments()  # create both schemas before the workers start
    optuna.create_study(study_name="other", storage=storage)
    command = [sys.executable, "-m", "src.train", "-m", "hparams_search=stability", "hydra.sweeper.n_trials=3",
               "hydra.sweeper.confirm.enabled=false",
               "hydra.sweeper.trials_per_batch=3", "hydra.sweeper.seeds_per_trial=2", "train.episodes=4",
               f"hydra.sweeper.storage={storage}"]  # fmt: skip
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking}
    workers = [
        subprocess.Popen(
            [*command, f"hydra.sweep.dir={tmp_path / f'w{k}'}"],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )  # fmt: skip
        for k in range(2)
    ]
    outputs = [w.communicate(timeout=600)[0] for w in workers]
    assert [w.returncode for w in workers] == [0, 0], [o[-2000:] for o in outputs]
    assert not [o for o in outputs if POSTGRES_PASSWORD in o]  # no log line holds it
    trials = optuna.load_study(study_name="stability", storage=storage).trials
    assert len(trials) == 6 and all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)
    assert len({tuple(sorted(t.params.items())) for t in trials}) == 6
    client = MlflowClient(tracking)
    runs = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id], max_results=1000)
    assert Counter((r.data.tags["run_kind"], r.info.status) for r in runs) == {
        ("sweep", "FINISHED"): 2, ("trial", "FINISHED"): 6, ("job", "FINISHED"): 12, ("setup", "FINISHED"): 6,
    }  # fmt: skip
    recorded = [v for r in runs for v in (r.info.run_name, *r.data.tags.values(), *r.data.params.values())]
    assert not [v for v in recorded if POSTGRES_PASSWORD in v]
    assert any("postgres:***@127.0.0.1" in v for v in recorded), [v for v in recorded if "127.0.0.1" in v]


def test_two_workers_carry_on_through_a_postgres_restart(tmp_path, postgres_url, postgres_server):
    """PostgreSQL (the study and the MLflow store) restarts while two workers run trials: both carry on (their
    calls wait for the database and reconnect); no trial is lost or counted twice, and every run ends."""
    storage, tracking = postgres_url("optuna"), postgres_url("mlflow")
    MlflowClient(tracking).search_experiments()
    optuna.create_study(study_name="other", storage=storage)
    command = [sys.executable, "-m", "src.train", "-m", "hparams_search=stability", "hydra.sweeper.n_trials=4",
               "hydra.sweeper.confirm.enabled=false",
               "hydra.sweeper.trials_per_batch=2", "hydra.sweeper.seeds_per_trial=2", "train.episodes=150",
               "hydra.sweeper.heartbeat_interval=1", "hydra/sweeper/pruner=none",
               f"hydra.sweeper.storage={storage}"]  # fmt: skip
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking}
    workers = [
        subprocess.Popen(
            [*command, f"hydra.sweep.dir={tmp_path / f'w{k}'}"],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )  # fmt: skip
        for k in range(2)
    ]
    watch = optuna.storages.RDBStorage(storage)  # one engine for every poll: an engine per poll held 100 clients
    try:

        def complete() -> bool:  # a trial is complete (the workers still at their others)
            trials = optuna.load_study(study_name="stability", storage=watch).trials if _study(watch) else []
            return any(t.state == optuna.trial.TrialState.COMPLETE for t in trials)

        until(complete, "a complete trial", workers[0], seconds=600)
        watch.engine.dispose()
        assert all(w.poll() is None for w in workers), "a worker ended before the restart"
        begin = time.monotonic()
        postgres_server.restart()
        restarted = time.monotonic() - begin
        outputs = [w.communicate(timeout=900)[0] for w in workers]
    finally:
        for w in workers:
            if w.poll() is None:
                w.kill()
    for k, output in enumerate(outputs):
        (tmp_path / f"w{k}.log").write_text(output)
    assert [w.returncode for w in workers] == [0, 0], [tmp_path / f"w{k}.log" for k in range(2)]
    trials = optuna.load_study(study_name="stability", storage=storage).trials
    assert len(trials) == 8 and all(t.state == optuna.trial.TrialState.COMPLETE for t in trials), trials
    assert len({tuple(sorted(t.params.items())) for t in trials}) == 8  # none twice
    client = MlflowClient(tracking)
    runs = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id], max_results=1000)
    assert Counter((r.data.tags["run_kind"], r.info.status) for r in runs) == {
        ("sweep", "FINISHED"): 2, ("trial", "FINISHED"): 8, ("job", "FINISHED"): 16, ("setup", "FINISHED"): 8,
    }  # fmt: skip
    trial_runs = {r.info.run_id for r in runs if r.data.tags["run_kind"] == "trial"}
    assert {t.user_attrs["mlflow_run_id"] for t in trials} == trial_runs
    waited = sum(o.count("is unreachable; waiting") for o in outputs)
    print(f"\nPostgreSQL restarted in {restarted:.1f} s mid-study: {waited} calls waited for it, runs lost 0")


def _study(storage: str | optuna.storages.BaseStorage) -> bool:
    return any(s.study_name == "stability" for s in optuna.get_all_study_summaries(storage))
