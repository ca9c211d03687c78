"""Tiny Optuna studies through the real command line."""

import os
import signal
import sqlite3
import subprocess
import sys
import warnings
from collections import Counter
from contextlib import closing
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient

from src.analysis.jobs import job_table
from src.analysis.study import seed_scores, seeds_objective
from tests.conftest import CONF, until

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def study_command(
    tmp_path: Path, uri: str, *overrides: str, name: str = "study", exit_code: int = 0, confirm: bool = False
) -> str:
    """A tiny study (4 trials of 2 seeds x 4 episodes); without the preset's confirmation unless ``confirm``."""
    command = [
        sys.executable, "-m", "src.train", "-m", "hparams_search=stability",
        "hydra.sweeper.n_trials=4", "hydra.sweeper.trials_per_batch=4", "hydra.sweeper.seeds_per_trial=2",
        f"hydra.sweeper.storage=sqlite:///{tmp_path / 'optuna.db'}", "train.episodes=4",
        f"hydra.sweep.dir={tmp_path / name}", f"hydra.sweeper.confirm.enabled={str(confirm).lower()}", *overrides,
    ]  # fmt: skip
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    out = subprocess.run(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         timeout=600)  # fmt: skip
    assert out.returncode == exit_code, out.stdout[-3000:]
    return out.stdout


def load(tmp_path: Path) -> optuna.Study:
    return optuna.load_study(study_name="stability", storage=f"sqlite:///{tmp_path / 'optuna.db'}")


def search_preset(tmp_path: Path, sampler: str, param: str) -> list[str]:
    """A search preset of one param with the given sampler, in a config folder of its own: its overrides."""
    conf = tmp_path / "conf" / "hparams_search"
    conf.mkdir(parents=True)
    (conf / "custom.yaml").write_text(
        "# @package _global_\n"
        f"defaults:\n  - override /hydra/sweeper: optuna\n  - override /hydra/sweeper/sampler: {sampler}\n"
        f"hydra:\n  mode: MULTIRUN\n  sweeper:\n    params:\n      {param}\n"
    )
    return [f"hydra.searchpath=[file://{tmp_path / 'conf'}]", "hparams_search=custom"]


def test_study_trials_runs_resume_and_best_params(tmp_path, tracking_uri):
    study_command(tmp_path, tracking_uri)
    study = load(tmp_path)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 4
    assert all(0 <= t.value < 1 for t in study.trials), [t.value for t in study.trials]
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    trial_runs = client.search_runs([experiment.experiment_id], "tags.run_kind = 'trial'")
    assert sorted(int(r.data.tags["trial_number"]) for r in trial_runs) == [0, 1, 2, 3]
    for run in trial_runs:
        assert "agent.lr" in run.data.params and "objective" in run.data.metrics
        children = client.search_runs([experiment.experiment_id], f"tags.mlflow.parentRunId = '{run.info.run_id}'")
        assert len(children) == 2 and all(c.data.tags["run_kind"] == "job" for c in children)

    study_command(tmp_path, tracking_uri, name="again")  # the same command resumes the study
    assert len(load(tmp_path).trials) == 8

    best = load(tmp_path).best_trial
    folder = tmp_path / "again" / "optuna"
    assert (folder / "history_objective.png").exists()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="train",
            overrides=[f"hydra.searchpath=[file://{folder / 'conf'}]", "experiment=stability_best"],
        )
    assert cfg.agent.lr == pytest.approx(best.params["agent.lr"])
    assert cfg.replay.capacity == best.params["replay.capacity"]
    assert str(list(cfg.agent.network.hidden_sizes)).replace(" ", "") == best.params["agent.network.hidden_sizes"]


def test_confirmation_trains_the_top_trials_again_on_fresh_seeds_and_resumes(tmp_path, tracking_uri):
    confirm = ["hydra.sweeper.confirm.top_k=2", "hydra.sweeper.confirm.seeds=4", "train.episodes=10"]
    study_command(tmp_path, tracking_uri, *confirm, confirm=True)
    study = load(tmp_path)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    top = sorted(complete, key=lambda t: (-t.value, t.number))[:2]
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    (sweep,) = client.search_runs([experiment], "tags.run_kind = 'sweep'")
    runs = client.search_runs([experiment], "tags.run_kind = 'confirmation'")
    assert sorted(int(r.data.tags["trial_number"]) for r in runs) == sorted(t.number for t in top)
    study_seeds = {int(j.data.tags["seed"]) for j in client.search_runs([experiment], "tags.run_kind = 'job'")
                   if client.get_run(j.data.tags["mlflow.parentRunId"]).data.tags["run_kind"] == "trial"}  # fmt: skip
    assert study_seeds == {0, 1}
    fresh = {}
    for run in runs:
        trial = study.trials[int(run.data.tags["trial_number"])]
        assert run.info.status == "FINISHED" and run.data.tags["mlflow.parentRunId"] == sweep.info.run_id
        assert run.data.params == {k: str(v) for k, v in trial.params.items()}
        m = run.data.metrics
        assert m["study_value"] == pytest.approx(trial.value)
        assert m["fresh_ci_low"] <= m["fresh_value"] <= m["fresh_ci_high"]
        jobs = client.search_runs([experiment], f"tags.mlflow.parentRunId = '{run.info.run_id}'")
        assert sorted(int(j.data.tags["seed"]) for j in jobs) == [2, 3, 4, 5]  # after the study's seeds 0-1
        assert all(j.data.params["agent.lr"] == str(trial.params["agent.lr"]) for j in jobs)
        curves = [np.array([x.value for x in client.get_metric_history(j.info.run_id, "episode_return")]) for j in jobs]
        diverged = [bool(j.data.metrics["diverged_at_episode"]) for j in jobs]
        assert m["fresh_value"] == pytest.approx(seeds_objective(curves, diverged, 0.0, 200.0, {"stable_gain": 1.0}))
        fresh[trial.number] = m["fresh_value"]
    confirmed = min(top, key=lambda t: (-fresh[t.number], -t.value, t.number)).number
    best = tmp_path / "study" / "optuna" / "conf" / "experiment" / "stability_best.yaml"
    text = best.read_text()
    assert f"Study winner: trial {study.best_trial.number} " in text
    assert f"Confirmed winner: trial {confirmed} (best on the fresh seeds)" in text
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"hydra.searchpath=[file://{best.parents[1]}]",
                                                       "experiment=stability_best"])  # fmt: skip
    assert cfg.agent.lr == pytest.approx(study.trials[confirmed].params["agent.lr"])
    table = pd.read_csv(tmp_path / "study" / "optuna" / "confirmation.csv")
    assert table.loc[table["confirmed_winner"], "trial"].tolist() == [confirmed]

    before = {r.info.run_id for r in client.search_runs([experiment], "tags.run_kind != 'sweep'", max_results=1000)}
    out = study_command(tmp_path, tracking_uri, *confirm, "hydra.sweeper.n_trials=0", name="again", confirm=True)
    after = {r.info.run_id for r in client.search_runs([experiment], "tags.run_kind != 'sweep'", max_results=1000)}
    assert after == before and "(2 read back from finished runs)" in out  # the rerun trains and adds nothing
    again = tmp_path / "again" / "optuna" / "conf" / "experiment" / "stability_best.yaml"
    assert f"Confirmed winner: trial {confirmed} " in again.read_text()


def test_sequential_confirmation_adds_fresh_seeds_until_the_comparison_settles_and_resumes(tmp_path, tracking_uri):
    auto = ["hydra.sweeper.confirm.top_k=2", "hydra.sweeper.confirm.seeds=auto", "hydra.sweeper.confirm.auto.batch=3",
            "hydra.sweeper.confirm.auto.cap=9", "train.episodes=10"]  # fmt: skip
    out = study_command(tmp_path, tracking_uri, *auto, "hydra.sweeper.confirm.auto.margin=1e-9", confirm=True)
    table = pd.read_csv(tmp_path / "study" / "optuna" / "confirmation.csv").sort_values("study_rank")
    (outcome,) = set(table["comparison"])
    used = int(table["fresh_seeds"].iloc[0].split("-")[1]) - 1  # fresh seeds from 2 (the study's are 0-1)
    assert set(table["fresh_seeds"]) == {f"2-{used + 1}"} and used in (3, 6, 9)
    assert out.count("confirm.seeds=auto, look ") == used // 3  # a look per batch, and none after the decision
    assert used == (9 if outcome == "open" else table["comparison_seeds"].iloc[0])
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    scores = []
    for row in table.itertuples():
        run = client.get_run(row.run_id)
        assert run.info.status == "FINISHED" and run.data.tags["comparison"] == outcome
        jobs = client.search_runs([experiment], f"tags.mlflow.parentRunId = '{row.run_id}'")
        jobs = sorted(jobs, key=lambda j: int(j.data.tags["seed"]))
        assert [int(j.data.tags["seed"]) for j in jobs] == list(range(2, used + 2))
        curves = [np.array([x.value for x in client.get_metric_history(j.info.run_id, "episode_return")]) for j in jobs]
        diverged = [bool(j.data.metrics["diverged_at_episode"]) for j in jobs]
        scores.append(seed_scores(curves, diverged, 0.0, 200.0, {"stable_gain": 1.0}))
        assert run.data.metrics["comparison_difference"] == pytest.approx(table["comparison_difference"].iloc[0])
    assert table["comparison_difference"].iloc[0] == pytest.approx(np.mean(scores[0] - scores[1]))  # paired by seed
    best = (tmp_path / "study" / "optuna" / "conf" / "experiment" / "stability_best.yaml").read_text()
    assert "# Sequential (confirm.seeds=auto): winner - runner-up on the fresh seeds " in best
    assert f"at {used} fresh seeds." in best

    before = {r.info.run_id for r in client.search_runs([experiment], "tags.run_kind != 'sweep'", max_results=1000)}
    again = study_command(tmp_path, tracking_uri, *auto, "hydra.sweeper.confirm.auto.margin=1e-9",
                          "hydra.sweeper.n_trials=0", name="again", confirm=True)  # fmt: skip
    after = {r.info.run_id for r in client.search_runs([experiment], "tags.run_kind != 'sweep'", max_results=1000)}
    assert after == before and "(2 read back from finished runs)" in again  # nothing trained again
    assert pd.read_csv(tmp_path / "again" / "optuna" / "confirmation.csv")["comparison"].tolist() == [outcome] * 2

    # a margin no difference of scores in [0, 1] can pass: equivalent at the first look
    wide = study_command(tmp_path, tracking_uri, *auto, "hydra.sweeper.confirm.auto.margin=10",
                         "hydra.sweeper.n_trials=0", name="wide", confirm=True)  # fmt: skip
    assert "no difference larger than 10 at 3 fresh seeds" in wide
    table = pd.read_csv(tmp_path / "wide" / "optuna" / "confirmation.csv")
    assert set(table["comparison"]) == {"equivalent"} and set(table["fresh_seeds"]) == {"2-4"}


def test_multi_objective_pareto_front(tmp_path, tracking_uri):
    study_command(tmp_path, tracking_uri, "hydra.sweeper.mode=multi", "hydra/sweeper/sampler=nsga2")
    study = load(tmp_path)
    assert len(study.directions) == 3 and study.best_trials
    assert (tmp_path / "study" / "optuna" / "pareto_front.yaml").exists()


def test_failing_trial_is_recorded_and_the_study_goes_on(tmp_path, tracking_uri):
    search = search_preset(tmp_path, "random", "agent.lr: choice(0.001,-1.0)")
    out = study_command(tmp_path, tracking_uri, *search, "hydra.sweeper.n_trials=6", "hydra.sweeper.trials_per_batch=3")
    states = [t.state for t in load(tmp_path).trials]
    assert len(states) == 6
    assert optuna.trial.TrialState.FAIL in states and optuna.trial.TrialState.COMPLETE in states, states
    assert "agent.lr must be a number > 0" in out


def test_command_line_sweeps_join_the_space_and_samplers_come_by_target(tmp_path, tracking_uri):
    search = search_preset(tmp_path, "grid", "agent.batch_size: choice(10,50)")
    out = study_command(tmp_path, tracking_uri, *search, "replay.capacity=50,100", "agent.lr=0.002")
    assert "sampler GridSampler" in out
    study = load(tmp_path)
    grid = sorted((t.params["agent.batch_size"], t.params["replay.capacity"]) for t in study.trials)
    assert grid == [(10, 50), (10, 100), (50, 50), (50, 100)]  # the grid over both, the CLI sweep included
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    jobs = client.search_runs([experiment.experiment_id], "tags.run_kind = 'job'")
    assert len(jobs) == 8 and {r.data.params["agent.lr"] for r in jobs} == {"0.002"}  # a plain override holds


def test_a_study_whose_trials_all_fail_exits_non_zero(tmp_path, tracking_uri):
    out = study_command(tmp_path, tracking_uri, "hydra.sweeper.n_trials=2", "agent.lr=-1", exit_code=1)
    assert "every trial of this worker failed" in out
    assert {t.state for t in load(tmp_path).trials} == {optuna.trial.TrialState.FAIL}


def test_pruned_trials_stop_training(tmp_path, tracking_uri):
    # every trial's first intermediate objective is below 0.99: all are pruned after 2 of 8 episodes
    study_command(tmp_path, tracking_uri, "train.episodes=8", "hydra/sweeper/pruner=threshold",
                  "hydra.sweeper.pruner.lower=0.99",
                  "hydra.sweeper.prune_every=2")  # fmt: skip
    trials = load(tmp_path).trials
    assert [t.state for t in trials] == [optuna.trial.TrialState.PRUNED] * 4
    assert all(list(t.intermediate_values) == [2] for t in trials)
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    jobs = client.search_runs([experiment.experiment_id], "tags.run_kind = 'job'")
    assert len(jobs) == 8 and all(r.info.status == "KILLED" and r.data.tags["pruned"] == "true" for r in jobs)
    # a pruned seed stops at the next episode end after the report: well before episode 8
    assert all(len(client.get_metric_history(r.info.run_id, "episode_return")) < 8 for r in jobs)


def test_a_study_on_the_basic_launcher_joins_its_sweep_and_a_pruner_there_fails_before_any_run(tmp_path, tracking_uri):
    out = study_command(tmp_path, tracking_uri, "hydra/launcher=basic", name="pruned", exit_code=1)
    assert "hydra.sweeper.pruner stops a trial's seeds while they train" in out
    assert "hydra/sweeper/pruner=none" in out
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    assert experiment is None or client.search_runs([experiment.experiment_id]) == []
    # without a pruner, each job alone (Hydra's run_job) joins the sweep as the population launcher's jobs do
    study_command(tmp_path, tracking_uri, "hydra/launcher=basic", "hydra/sweeper/pruner=none",
                  "hydra.sweeper.n_trials=2")  # fmt: skip
    experiment = client.get_experiment_by_name("ddqn-stability")
    (sweep,) = client.search_runs([experiment.experiment_id], "tags.run_kind = 'sweep'")
    trials = client.search_runs([experiment.experiment_id], "tags.run_kind = 'trial'")
    jobs = client.search_runs([experiment.experiment_id], "tags.run_kind = 'job'")
    assert len(trials) == 2 and len(jobs) == 4 and sweep.info.status == "FINISHED"
    assert {r.data.tags["sweep_id"] for r in [*trials, *jobs]} == {sweep.data.tags["sweep_id"]}
    assert {r.data.tags["mlflow.parentRunId"] for r in jobs} == {r.info.run_id for r in trials}


def study_process(tmp_path: Path, uri: str, name: str, *overrides: str) -> subprocess.Popen:
    command = [
        sys.executable, "-m", "src.train", "-m", "hparams_search=stability", "hydra.sweeper.seeds_per_trial=2",
        f"hydra.sweeper.storage=sqlite:///{tmp_path / 'optuna.db'}", f"hydra.sweep.dir={tmp_path / name}", *overrides,
    ]  # fmt: skip
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    return subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # fmt: skip


def finish(process: subprocess.Popen, seconds: float = 600) -> str:
    """The process's output once it has ended; its whole session is killed if it runs longer than ``seconds``."""
    try:
        return process.communicate(timeout=seconds)[0]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)


def create_stores(tmp_path: Path, uri: str) -> None:
    """Both stores exist before the workers start (their schema migrations would race)."""
    MlflowClient(uri).search_experiments()
    optuna.create_study(study_name="other", storage=f"sqlite:///{tmp_path / 'optuna.db'}")


def test_two_workers_at_once_share_the_study(tmp_path, tracking_uri):
    create_stores(tmp_path, tracking_uri)
    small = ["hydra.sweeper.n_trials=4", "hydra.sweeper.trials_per_batch=2", "train.episodes=4",
             "hydra.sweeper.confirm.seeds=4"]  # fmt: skip
    workers = [study_process(tmp_path, tracking_uri, f"worker{k}", *small) for k in range(2)]
    outputs = [finish(w) for w in workers]
    assert [w.returncode for w in workers] == [0, 0], [o[-2000:] for o in outputs]
    trials = load(tmp_path).trials
    assert len(trials) == 8 and all(t.state == optuna.trial.TrialState.COMPLETE for t in trials), trials
    assert len({tuple(sorted(t.params.items())) for t in trials}) == 8  # no param set twice
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    runs = client.search_runs([experiment], max_results=1000)
    assert not [r for r in runs if r.info.status == "RUNNING"]
    sweeps = [r for r in runs if r.data.tags["run_kind"] == "sweep"]
    assert len(sweeps) == 2 and all(r.info.status == "FINISHED" and r.data.tags["study_name"] == "stability"
                                    for r in sweeps)  # fmt: skip
    for trial in trials:
        run = client.get_run(trial.user_attrs["mlflow_run_id"])
        assert run.data.tags["trial_number"] == str(trial.number) and run.data.tags["study_name"] == "stability"
    # the worker that told the last trial confirmed the study's top 3, and no confirmation was trained twice
    confirmations = [r for r in runs if r.data.tags["run_kind"] == "confirmation"]
    top = sorted(trials, key=lambda t: (-t.value, t.number))[:3]
    assert {r.data.tags["trial_number"] for r in confirmations} >= {str(t.number) for t in top}
    assert len({r.data.tags["confirm_id"] for r in confirmations}) == len(confirmations)


def test_a_dead_workers_trials_are_retried_by_another(tmp_path, tracking_uri):
    create_stores(tmp_path, tracking_uri)
    beat = ["hydra.sweeper.n_trials=2", "hydra.sweeper.trials_per_batch=2", "hydra.sweeper.heartbeat_interval=1",
            "hydra.sweeper.grace_period=3", "hydra/sweeper/pruner=none", "hydra.sweeper.confirm.seeds=4"]  # fmt: skip
    doomed = study_process(tmp_path, tracking_uri, "doomed", *beat, "train.episodes=400")
    client = MlflowClient(tracking_uri)

    def beating() -> bool:  # its 4 seeds train, both trials beating (a trial killed mid-ask would never go stale)
        return len(running_jobs(client)) == 4 and heartbeats(tmp_path) == 2

    assert until(beating, "the doomed worker trains its 2 trials", doomed, seconds=120), "the doomed worker ended"
    doomed.kill()  # SIGKILL: no cleanup, its trials stay RUNNING with a stale heartbeat, its runs RUNNING
    finish(doomed)
    # the survivor fails and retries stale trials when it starts: wait until Optuna itself finds them stale
    # (heartbeat older than the grace period, on the database's clock of whole seconds; the check is Optuna's
    # private _get_stale_trial_ids, so a change of it fails here loudly)
    with warnings.catch_warnings():  # heartbeats are experimental in Optuna 5
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        storage = optuna.storages.RDBStorage(
            f"sqlite:///{tmp_path / 'optuna.db'}", heartbeat_interval=1, grace_period=3
        )
    study_id = storage.get_study_id_from_name("stability")
    until(lambda: len(storage._get_stale_trial_ids(study_id)) == 2, "the doomed trials go stale", seconds=60)
    survivor = study_process(tmp_path, tracking_uri, "survivor", *beat, "train.episodes=4")
    output = finish(survivor)
    assert survivor.returncode == 0, output[-3000:]
    trials = load(tmp_path).trials
    failed = [t for t in trials if t.state == optuna.trial.TrialState.FAIL]
    retried = [optuna.storages.RetryHeartbeatStaleTrialCallback.retried_trial_number(t) for t in trials]
    assert len(failed) == 2 and sorted(n for n in retried if n is not None) == sorted(t.number for t in failed)
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials if t not in failed), trials
    # the survivor ended the dead worker's runs FAILED, with the reason; none is left RUNNING
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    runs = client.search_runs([experiment], max_results=1000)
    assert not [r for r in runs if r.info.status == "RUNNING"]
    (dead,) = [r for r in runs if r.data.tags["run_kind"] == "sweep" and r.data.tags["sweep_dir"].endswith("doomed")]
    sweep_id = dead.data.tags["sweep_id"]
    abandoned = [r for r in runs if r.data.tags.get("sweep_id") == sweep_id]
    assert Counter(r.data.tags["run_kind"] for r in abandoned) == {"sweep": 1, "trial": 2, "job": 4}
    assert all(r.info.status == "FAILED" and "no heartbeat" in r.data.tags["end_reason"] for r in abandoned)
    assert {t.user_attrs["mlflow_run_id"] for t in failed} <= {r.info.run_id for r in abandoned}
    # the same command again (a new sweep run: a study's command adds trials) resumes the study; its report and
    # every later one ignore the failed runs, which stay as they ended
    again = study_process(tmp_path, tracking_uri, "doomed", *beat, "train.episodes=400")
    output = finish(again)
    assert again.returncode == 0, output[-3000:]
    assert all(client.get_run(r.info.run_id).info.status == "FAILED" for r in abandoned)
    (rerun,) = client.search_runs([experiment], "tags.run_kind = 'sweep' and attributes.status = 'FINISHED'"
                                  f" and tags.sweep_dir = '{tmp_path / 'doomed'}'")  # fmt: skip
    reported = job_table(client, experiment, rerun.data.tags["sweep_id"])  # its 4 seeds, and any confirmations
    assert len(reported) >= 4 and not set(reported["run_id"]) & {r.info.run_id for r in abandoned}
    assert not [r for r in client.search_runs([experiment], max_results=1000) if r.info.status == "RUNNING"]
    states = Counter(t.state for t in load(tmp_path).trials)  # 2 failed; 2 retried and 2 new complete
    assert states[optuna.trial.TrialState.FAIL] == 2 and states[optuna.trial.TrialState.COMPLETE] >= 4


def running_jobs(client: MlflowClient) -> list:
    experiment = client.get_experiment_by_name("ddqn-stability")
    if experiment is None:
        return []
    return client.search_runs([experiment.experiment_id], "tags.run_kind = 'job' and attributes.status = 'RUNNING'")


def heartbeats(tmp_path: Path) -> int:
    """How many trials of the storage have a heartbeat (Optuna's RDB schema: its table trial_heartbeats)."""
    with closing(sqlite3.connect(tmp_path / "optuna.db")) as db:
        return db.execute("select count(*) from trial_heartbeats").fetchone()[0]


def load_or_none(tmp_path: Path) -> list:
    try:
        return load(tmp_path).trials
    except KeyError:  # the study does not exist yet
        return []
