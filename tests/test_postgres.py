"""PostgreSQL as the Optuna storage and the MLflow backend: a real server (tests/conftest.py), two Optuna workers
on one study, and no password in any run, tag, param or log line."""

import os
import subprocess
import sys
from collections import Counter

import optuna
import pytest
from mlflow.tracking import MlflowClient

from tests.conftest import POSTGRES_PASSWORD

pytestmark = pytest.mark.slow


def test_two_workers_on_postgres_record_no_password(tmp_path, postgres_url):
    storage, tracking = postgres_url("optuna"), postgres_url("mlflow")
    MlflowClient(tracking).search_experiments()  # create both schemas before the workers start
    optuna.create_study(study_name="other", storage=storage)
    command = [sys.executable, "-m", "src.train", "-m", "hparams_search=stability", "hydra.sweeper.n_trials=3",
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
