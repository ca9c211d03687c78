"""The entry point: paper defaults, one tracked MLflow run, run status, bad input."""

import json
import os
import re
import subprocess
import sys
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from hydra.errors import ConfigCompositionException
from mlflow.tracking import MlflowClient

from src.analysis import metrics
from src.config import ConfigError
from src.engine.kernels import build_identity
from src.engine.loop import engine_source
from src.execution.job_runs import job_names
from src.tracking import connection
from src.train import train
from tests.conftest import TINY, mlflow_ui, nothing_tracked

ROOT = Path(__file__).resolve().parents[1]


def test_defaults_are_the_papers(make_cfg):
    cfg = make_cfg()
    assert cfg.env.id == "CartPole-v0" and (cfg.env.r_min, cfg.env.r_max) == (0, 200)
    assert cfg.train.episodes == 50 and cfg.agent.gamma == 0.99
    assert cfg.replay.capacity == 500 and cfg.agent.batch_size == 10 and cfg.replay.with_replacement
    assert list(cfg.agent.network.hidden_sizes) == [16, 16] and cfg.agent.lr == 0.001
    assert cfg.agent.target_sync_episodes == 10 and cfg.agent.fit_batch_size == 32
    assert cfg.exploration.kind == "boltzmann" and (cfg.exploration.start, cfg.exploration.end) == (10.0, 0.1)
    assert cfg.seed == 0


def only_run(client):
    (experiment,) = [e for e in client.search_experiments() if e.name == "ddqn-stability"]
    (run,) = client.search_runs([experiment.experiment_id])
    return run


def test_one_tracked_run(make_cfg, client):
    summary = train(make_cfg(*TINY, "seed=3")).summary
    run = only_run(client)
    assert run.info.status == "FINISHED"
    for key in ("seed", "train.episodes", "agent.batch_size", "replay.capacity", "env.id"):
        assert key in run.data.params
    assert not [key for key in run.data.params if key.startswith("mlflow.")]  # settings only, no plumbing
    assert run.data.params["seed"] == "3" and run.data.tags["seed"] == "3"
    assert run.data.params["replay.with_replacement"] == "true" and run.data.params["agent.fit_batch_size"] == "32"
    assert run.info.run_name == "cap50-b10-s3"
    for key in ("mlflow.source.git.commit", "mlflow.user", "mlflow.source.name", "mlflow.source.type"):
        assert run.data.tags[key]
    # e.g. native | cc (Debian 12.2.0 ...) | x86_64 | CPU | engine 3f2a... (the digest of src/engine's code)
    assert run.data.tags["engine_build"] == f"{build_identity()} | engine {engine_source()}"
    kind = client.get_experiment(run.info.experiment_id).tags["mlflow.experimentKind"]
    assert kind == "custom_model_development"  # the UI opens it on its runs, not as GenAI
    history = {
        name: client.get_metric_history(run.info.run_id, name)
        for name in ("episode_return", "loss", "temperature", "mean_max_q", "grad_steps")
    }
    assert all([m.step for m in values] == [1, 2, 3] for values in history.values())
    returns = [m.value for m in history["episode_return"]]
    assert summary["convergence_stability"] == pytest.approx(metrics.convergence_stability(returns, 0, 200))
    assert run.data.metrics["learnings"] == pytest.approx(metrics.learnings(returns, 0, 200))
    assert [m.value for m in history["temperature"]] == pytest.approx([10.0, 1.0, 0.1])
    assert all(m.value >= 1 for m in history["grad_steps"])
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert artifacts == {"config.yaml", "learning_curve.png", "agent"}  # agent/: the final network (test_evaluate)
    assert run.data.params["engine.name"] == "native" and run.data.params["engine.device"] == "cpu"  # what ran
    local = Path(run.info.artifact_uri.removeprefix("file://"))
    assert yaml.safe_load((local / "config.yaml").read_text())["replay"]["capacity"] == 50
    assert (local / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"


def test_same_seed_same_curve(make_cfg, client):
    first, second, other = (train(make_cfg(*TINY, f"seed={s}")).summary for s in (7, 7, 8))
    assert first == second
    runs = client.search_runs([only_experiment_id(client)], order_by=["attributes.start_time"])
    curves = [[m.value for m in client.get_metric_history(r.info.run_id, "episode_return")] for r in runs]
    assert curves[0] == curves[1] and curves[0] != curves[2]
    assert other != first


def only_experiment_id(client):
    return client.get_experiment_by_name("ddqn-stability").experiment_id


@pytest.mark.parametrize(
    "override, key",
    [
        ("agent.batch_size=0", "agent.batch_size"),
        ("replay.capacity=-5", "replay.capacity"),
        ("train.episodes=1", "train.episodes"),
        ("env.id=NoSuchEnv-v0", "env.id"),
        ("env.id=Pendulum-v1", "Discrete action space"),
        ("exploration.start=0", "exploration.start"),
        ("exploration.end=-1.0", "exploration.end"),
        ("exploration.schedule=cosine", "exploration.schedule"),
        ("agent.gamma=1.5", "agent.gamma"),
        ("agent.lr=0", "agent.lr"),
        ("agent.fit_batch_size=0", "agent.fit_batch_size"),
        ("agent.network.hidden_sizes=[]", "agent.network.hidden_sizes"),
        ("exploration.end=0", "exploration.end"),  # a temperature of 0
        ("env.id=Acrobot-v1", "use env=acrobot"),  # CartPole's bounds would clip every Acrobot return
        ("agent.loss=l1", "agent.loss"),
        ("engine.name=jax", "engine.name"),
        ("engine=native agent/network=dueling", "use engine=torch"),  # the kernels implement the MLP only
        ("engine=torch engine.device=cuda:7", "engine.device='cuda:7' is not available"),  # no such GPU here
        ("engine=torch agent.network._target_=no.such.Module", "cannot import 'no.such.Module'"),
        ("engine=torch +agent.network.width=3", "cannot be built from its keys"),
        ("+agent.learning_rate=0.1", "agent.learning_rate is not a key"),  # added with +, but not in the schema
        ("+exploration.decay=0.5", "exploration.decay is not a key"),
    ],
)
def test_bad_config_stops_before_anything(make_cfg, tracking_uri, override, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        train(make_cfg(*override.split()))
    assert nothing_tracked(tracking_uri)


@pytest.mark.parametrize(
    "override, message",
    [
        ("agent.double=maybe", "agent.double"),
        ("replay.capacity=abc", "replay.capacity"),
        ("seed=2**70", "seed"),
        ("env.r_min=low", "env.r_min"),
        ("agent.adam_betas=[a,b]", "agent.adam_betas"),
    ],
)
def test_a_value_of_the_wrong_type_stops_when_composed(make_cfg, tracking_uri, override, message):
    """The structured-config schema types every key: Hydra names the key and the type it wants."""
    with pytest.raises(ConfigCompositionException, match=re.escape(message)) as error:
        make_cfg(override)
    assert "Value" in str(error.value.__cause__) or "Key" in str(error.value.__cause__) or "not" in str(error.value)
    assert nothing_tracked(tracking_uri)


def test_an_env_without_a_preset_takes_the_bounds_it_defines_or_stops(make_cfg, tracking_uri):
    """``env.id`` alone: a preset's bounds stay with its env (``${for_env:...}``). An env that defines its
    reward range gets its own bounds; one that does not stops, naming env.r_min and env.r_max; bounds given on
    the command line are kept."""
    with pytest.raises(ConfigError, match=r"set env.r_min and env.r_max"):
        train(make_cfg(*TINY, "env.id=TestBoundless-v0"))
    assert nothing_tracked(tracking_uri)
    ranged, client = train(make_cfg(*TINY, "env.id=TestRanged-v0")), MlflowClient(tracking_uri)
    params = client.get_run(ranged.run_id).data.params
    assert (params["env.r_min"], params["env.r_max"], params["env.max_episode_steps"]) == ("-20.0", "40.0", "null")
    kept = train(make_cfg(*TINY, "env.id=TestBoundless-v0", "env.r_min=0", "env.r_max=200"))
    assert client.get_run(kept.run_id).data.params["env.r_max"] == "200.0"


def test_minibatch_larger_than_memory_without_replacement(make_cfg, tracking_uri):
    cfg = make_cfg("replay.with_replacement=false", "replay.capacity=50", "agent.batch_size=150")
    with pytest.raises(ConfigError, match=r"agent.batch_size must be <= replay.capacity \(50\)"):
        train(cfg)
    assert nothing_tracked(tracking_uri)
    # with replacement, the paper's full cross grid has this cell
    train(make_cfg(*TINY, "agent.batch_size=150"))


@pytest.mark.parametrize("error, status", [(RuntimeError("boom"), "FAILED"), (KeyboardInterrupt(), "KILLED")])
def test_failed_or_interrupted_run_is_not_left_running(make_cfg, client, monkeypatch, error, status):
    def broken(*args, **kwargs):
        raise error

    monkeypatch.setattr("src.execution.execute.train_population", broken)
    with pytest.raises(type(error)):
        train(make_cfg(*TINY))
    assert only_run(client).info.status == status


@pytest.mark.parametrize(
    "preset, env_id, limit, auto",
    [
        ("cartpole", "CartPole-v0", 200, "gymnasium"),
        ("cartpole_v1", "CartPole-v1", 500, "gymnasium"),
        ("acrobot", "Acrobot-v1", 500, "envpool"),
        ("mountaincar", "MountainCar-v0", 200, "envpool"),
        ("lunarlander", "LunarLander-v3", 1000, "envpool"),
    ],
)
@pytest.mark.parametrize(
    "backend", ["auto", *(pytest.param(b, marks=pytest.mark.slow) for b in ("gymnasium", "envpool"))]
)
def test_env_presets_train_to_a_finished_run(make_cfg, client, preset, env_id, limit, auto, backend):
    """Each preset on each env backend; auto is CartPole's own batched path for CartPole, else EnvPool."""
    outcome = train(make_cfg(f"env={preset}", f"env.backend={backend}", "train.episodes=2", "replay.capacity=50"))
    run = only_run(client)
    assert run.info.status == "FINISHED" and run.data.params["env.id"] == env_id
    assert run.data.params["env.backend"] == (auto if backend == "auto" else backend)
    assert run.data.params["env.max_episode_steps"] == str(limit)
    lengths = [m.value for m in client.get_metric_history(run.info.run_id, "episode_length")]
    assert len(lengths) == 2 and max(lengths) <= limit
    assert outcome.summary["episodes_out_of_bounds"] == 0


def test_a_shorter_episode_limit_is_applied(make_cfg, client):
    train(make_cfg("env=mountaincar", "env.max_episode_steps=30", "train.episodes=2", "replay.capacity=50"))
    lengths = [m.value for m in client.get_metric_history(only_run(client).info.run_id, "episode_length")]
    assert lengths == [30, 30]  # MountainCar is never solved by chance in 30 steps


def test_returns_outside_the_bounds_are_clipped_for_the_metrics_and_counted(make_cfg, client):
    outcome = train(make_cfg(*TINY, "env.r_max=5"))  # every CartPole episode lasts more than 5 steps
    run = only_run(client)
    assert run.info.status == "FINISHED" and run.data.metrics["episodes_out_of_bounds"] == 3
    assert outcome.summary["convergence_stability"] == 1.0  # all three clipped to 5: a flat curve
    assert min(m.value for m in client.get_metric_history(run.info.run_id, "episode_return")) > 5  # logged as is


def test_alternatives_run(make_cfg, client):
    for overrides in (
        ["exploration=epsilon_greedy"],
        ["exploration.schedule=linear", "agent.fit_batch_size=null", "env.truncation_as_terminal=true"],
        ["replay.with_replacement=false", "agent.batch_size=50"],
    ):
        summary = train(make_cfg(*TINY, *overrides)).summary
        assert 0 <= summary["convergence_stability"] <= 1
    epsilon_run = client.search_runs([only_experiment_id(client)], order_by=["attributes.start_time"])[0]
    assert [m.value for m in client.get_metric_history(epsilon_run.info.run_id, "epsilon")] == pytest.approx(
        np.linspace(1.0, 0.01, 3)
    )


@pytest.mark.slow
def test_command_line(tmp_path, tracking_uri, client):
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking_uri}
    out = subprocess.run(
        [sys.executable, "-m", "src.train", *TINY, f"hydra.run.dir={tmp_path / 'out'}"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "convergence_stability=" in out.stdout
    run = only_run(client)
    assert run.data.tags["overrides"] == " ".join(TINY)  # Hydra's task overrides
    assert (tmp_path / "out" / ".hydra" / "config.yaml").exists()
    bad = subprocess.run(
        [sys.executable, "-m", "src.train", "agent.batch_size=-1", f"hydra.run.dir={tmp_path / 'bad'}"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode != 0 and "agent.batch_size must be an integer >= 1, got -1" in bad.stderr


def test_tracking_uri_precedence(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert connection.tracking_uri(None) == f"sqlite:///{ROOT / 'mlruns' / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:////tmp/elsewhere.db")
    assert connection.tracking_uri(None) == "sqlite:////tmp/elsewhere.db"
    assert connection.tracking_uri("sqlite:////tmp/configured.db") == "sqlite:////tmp/configured.db"


@pytest.mark.slow
def test_mlflow_ui_shows_the_run(make_cfg, tracking_uri, tmp_path):
    """The README's `mlflow ui --backend-store-uri sqlite:///...` serves the run."""
    train(make_cfg(*TINY))
    with mlflow_ui(tmp_path, tracking_uri, program=("mlflow",)) as ui:  # the UI and its workers stop after
        request = urllib.request.Request(
            f"{ui.url}/api/2.0/mlflow/runs/search",
            data=json.dumps({"experiment_ids": ["1"]}).encode(),
            headers={"Content-Type": "application/json"},
        )
        body = json.load(urllib.request.urlopen(request, timeout=120))  # a bound for a hung server only
    (run,) = body["runs"]
    assert run["info"]["status"] == "FINISHED"


def test_job_names_show_the_axes_what_varies_and_the_seed():
    def job(seed: int, lr: float, overrides: list[str]) -> SimpleNamespace:
        resolved = {"seed": seed, "replay": {"capacity": 500}, "agent": {"batch_size": 10, "lr": lr}}
        return SimpleNamespace(resolved=resolved, agent=SimpleNamespace(seed=seed), overrides=overrides)

    jobs = [
        job(
            0,
            0.01,
            ["agent.lr=0.01", "train.episodes=20", "seed=0", "mlflow.parent_run_id=x", "hydra.launcher.workers=2"],
        ),
        job(1, 0.02, ["agent.lr=0.02", "train.episodes=20", "seed=1"]),
    ]
    assert job_names(jobs) == ["cap500-b10-lr=0.01-s0", "cap500-b10-lr=0.02-s1"]
    assert job_names(jobs[:1]) == ["cap500-b10-s0"]  # alone, nothing varies


def test_a_diverged_agent_finishes_marked_and_counted(make_cfg, client):
    outcome = train(make_cfg(*TINY, "agent.lr=1e8"))  # the loss is NaN from the first Adam steps
    run = only_run(client)
    assert run.info.status == "FINISHED" and run.data.tags["diverged"] == "true"
    assert run.data.metrics["diverged_at_episode"] == 1 == outcome.summary["diverged_at_episode"]


def test_a_greedy_end_of_a_linear_epsilon_trains(make_cfg, client):
    train(make_cfg(*TINY, "exploration=epsilon_greedy", "exploration.end=0"))  # the engine agrees with the check
    run = only_run(client)
    assert run.info.status == "FINISHED"
    assert [m.value for m in client.get_metric_history(run.info.run_id, "epsilon")] == [1.0, 0.5, 0.0]


@pytest.mark.slow
def test_without_a_compiler_native_stops_and_auto_trains_with_torch(tmp_path):
    store = tmp_path / "mlruns" / "mlflow.db"
    env = {**os.environ, "CC": "no-such-cc", "DDQN_STABILITY_CACHE": str(tmp_path / "cache"),
           "MLFLOW_TRACKING_URI": f"sqlite:///{store}"}  # fmt: skip
    command = [sys.executable, "-m", "src.train", *TINY]
    out = subprocess.run([*command, "engine=native"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert out.returncode != 0 and "need a C compiler: 'no-such-cc' was not found" in out.stderr
    assert not store.exists()

    out = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)  # engine=auto
    assert out.returncode == 0, out.stderr
    assert "engine: torch on cpu (auto: the training kernels need a C compiler" in out.stdout  # Hydra's log
    (run,) = connection.client_for(f"sqlite:///{store}").search_runs(["1"])
    assert run.info.status == "FINISHED" and run.data.params["engine.name"] == "torch"
    assert run.data.tags["engine_build"].startswith("torch 2.")
