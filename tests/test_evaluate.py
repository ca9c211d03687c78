"""Saved agents: each engine's final network in its run, reloaded into the config's module and replayed."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from src.agents import load_agent
from src.engine.envs import check_env
from src.evaluate import evaluate
from src.tracking.run_schema import RunKind
from src.train import train
from tests.conftest import CONF, TINY


def evaluate_cfg(run_id: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="evaluate", overrides=[f"run_id={run_id}", *overrides])


def runs_of_kind(client, kind):
    experiment = client.get_experiment_by_name("ddqn-stability")
    return client.search_runs([experiment.experiment_id], f"tags.run_kind = '{kind}'")


@pytest.mark.parametrize(
    "engine", [["engine=native"], ["engine=torch"], ["engine=torch", "agent/network=dueling"]], ids=str
)
def test_a_saved_agent_reloads_into_its_module_and_replays(make_cfg, client, engine):
    job = train(make_cfg(*TINY, "train.episodes=6", *engine))
    network, config = load_agent(client, job.run_id)
    assert type(network).__name__ == ("Dueling" if "agent/network=dueling" in engine else "MLP")
    assert config["engine"]["name"] == engine[0].split("=")[1]  # the engine that ran is in the saved config
    q = network(torch.zeros(check_env("CartPole-v0")[0]))
    assert q.shape == (2,) and torch.isfinite(q).all()

    first = evaluate(evaluate_cfg(job.run_id, "episodes=3", "seed=5"))
    again = evaluate(evaluate_cfg(job.run_id, "episodes=3", "seed=5"))
    np.testing.assert_array_equal(first.returns, again.returns)  # greedy and seeded: the same episodes
    run = client.get_run(first.run_id)
    assert run.info.status == "FINISHED" and run.data.tags["run_kind"] == RunKind.EVALUATION
    assert run.data.tags["mlflow.parentRunId"] == job.run_id
    assert run.data.metrics["eval_mean_return"] == pytest.approx(first.returns.mean())
    assert [m.step for m in client.get_metric_history(first.run_id, "eval_return")] == [1, 2, 3]
    assert len(runs_of_kind(client, RunKind.JOB)) == 1  # evaluation runs are not job runs


def test_video_of_the_first_episodes(make_cfg, client):
    pytest.importorskip("moviepy")
    job = train(make_cfg(*TINY))
    evaluation = evaluate(evaluate_cfg(job.run_id, "episodes=2", "video=true", "video_episodes=1"))
    (video,) = client.list_artifacts(evaluation.run_id, "videos")
    assert video.path.endswith(".mp4") and video.file_size > 1000


def test_a_run_without_saved_agent_is_refused_and_nothing_is_logged(make_cfg, client):
    job = train(make_cfg(*TINY, "mlflow.log_agent=false"))
    assert "agent" not in {a.path for a in client.list_artifacts(job.run_id)}
    with pytest.raises(FileNotFoundError, match="mlflow.log_agent=true"):
        evaluate(evaluate_cfg(job.run_id))
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        evaluate(evaluate_cfg(job.run_id, "episodes=0"))
    assert runs_of_kind(client, RunKind.EVALUATION) == []


@pytest.mark.slow
def test_the_command_line(make_cfg, client, tracking_uri):
    job = train(make_cfg(*TINY))
    command = [sys.executable, "-m", "src.evaluate", f"run_id={job.run_id}", "episodes=2"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "eval_mean_return=" in done.stdout
    (run,) = runs_of_kind(client, RunKind.EVALUATION)
    assert run.info.run_name == "eval-cap50-b10-s0"
