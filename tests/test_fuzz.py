"""A fuzz test over the public keys and some bad values: every config either stops with a message and leaves no
run behind, or trains to a FINISHED run. Never a FAILED or RUNNING one."""

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mlflow.tracking import MlflowClient
from omegaconf.errors import OmegaConfBaseException

from src.config import ConfigError
from src.train import train
from tests.conftest import CONF, fresh_store, nothing_tracked

VALUES = {
    "seed": ["0", "7", "-1", "2**70", "x"],
    "train.episodes": ["2", "3", "1", "0", "-3", "2.5"],
    "replay.capacity": ["50", "10", "0", "-1", "1e3"],
    "replay.with_replacement": ["true", "false", "maybe"],
    "agent.batch_size": ["1", "10", "150", "0"],
    "agent.fit_batch_size": ["null", "1", "32", "0"],
    "agent.network.hidden_sizes": ["[8]", "[16,16]", "[]", "[0]", "[-4,4]"],
    "agent.lr": ["0.001", "0", "-1", "1e8", "nan", "inf"],
    "agent.gamma": ["0", "0.99", "1", "1.5", "-0.1"],
    "agent.adam_eps": ["1e-7", "0", "-1"],
    "agent.adam_betas": ["[0.9,0.999]", "[1.0,0.9]", "[0.5]"],
    "agent.target_sync_episodes": ["1", "10", "0"],
    "exploration": ["boltzmann", "epsilon_greedy"],
    "exploration.start": ["1.0", "10.0", "0", "-1"],
    "exploration.end": ["0.1", "0", "0.5", "-0.5"],
    "exploration.schedule": ["linear", "exponential", "cosine"],
    "env": ["cartpole", "cartpole_v1", "acrobot", "mountaincar"],
    "env.max_episode_steps": ["null", "20", "0"],
    "env.truncation_as_terminal": ["true", "false"],
    "env.backend": ["auto", "gymnasium", "envpool", "jax"],
    "env.r_min": ["0", "-500", "300"],
    "env.r_max": ["200", "0", "-1", "null"],
    "env.id": ["CartPole-v0", "Acrobot-v1", "TestRanged-v0", "TestBoundless-v0", "NoSuchEnv-v0"],
    "agent.double": ["true", "false", "maybe"],
    "agent.loss": ["mse", "huber", "l1"],
    "agent.fit_targets": ["minibatch", "chunk", "all"],
    "engine": ["native", "torch"],
    "+agent.learning_rate": ["0.1"],
}
GROUPS = ("env", "exploration", "engine")
overrides = st.dictionaries(st.sampled_from(sorted(VALUES)), st.just(None), min_size=1, max_size=4).flatmap(
    lambda keys: st.fixed_dictionaries({key: st.sampled_from(VALUES[key]) for key in keys})
)


@pytest.mark.slow
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(overrides)
def test_a_config_stops_cleanly_or_finishes(tmp_path_factory, monkeypatch, store_template, chosen):
    uri = fresh_store(store_template, tmp_path_factory.mktemp("fuzz") / "mlruns" / "mlflow.db")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    groups = [f"{k}={v}" for k, v in chosen.items() if k in GROUPS]  # groups first
    keys = [f"{k}={v}" for k, v in chosen.items() if k not in GROUPS]
    try:
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose(config_name="train", overrides=["train.episodes=2", "replay.capacity=20", *groups, *keys])
    except (HydraException, OmegaConfBaseException):  # a value of the wrong type: Hydra's own message
        return
    try:
        outcome = train(cfg)
    except ConfigError as error:
        assert str(error).startswith("invalid config") or "job" in str(error)
        assert nothing_tracked(uri), "a run was tracked for an invalid config"
        return
    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id])
    assert run.info.status == "FINISHED" and run.info.run_id == outcome.run_id, chosen


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_a_non_finite_learning_rate_stops(make_cfg, tracking_uri, value):
    with pytest.raises(ConfigError, match="agent.lr"):
        train(make_cfg(f"agent.lr={value}"))
    assert nothing_tracked(tracking_uri)
