"""Jobs that differ only in their seed are one setup: grouped from their overrides, composed once, their
``.hydra`` files filled from the setup's."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.types import RunMode
from hypothesis import given
from hypothesis import strategies as st
from omegaconf import OmegaConf

from hydra_plugins.ddqn_stability._compose import FastSweepComposer
from hydra_plugins.ddqn_stability._jobs import SEED_MARK, JobConfigs
from src.config import ConfigError
from src.execution.batch import SetupJobs, group_by_setup, interpolates_seed, seed_override
from src.execution.plan import plan_jobs
from tests.conftest import CONF


def test_a_plain_seed_override_is_read_and_anything_else_is_not():
    assert seed_override(["a=1", "seed=12"]) == 12
    assert seed_override(["a=1"]) is None
    for odd in ("seed=012", "seed=-1", "seed=1e3", "seed=${x}", "seed= 1"):
        assert seed_override(["a=1", odd]) is None, odd
    assert seed_override(["seed=1", "seed=2"]) is None


def test_jobs_group_by_everything_but_their_seed_in_order_of_first_appearance():
    jobs = [
        ["cap=1", "seed=0"],
        ["cap=2", "seed=0"],
        ["cap=1", "seed=1"],
        ["cap=1", "seed=${x}"],  # not a plain seed: a setup of its own
        ["seed=2", "cap=1"],  # the same setup, its overrides in another order
        ["cap=2", "seed=5"],
        ["cap=1"],  # its seed from the config
        ["cap=1"],
    ]
    assert group_by_setup(jobs) == [[0, 2, 4], [1, 5], [3], [6], [7]]


@given(st.lists(st.tuples(st.sampled_from(["a=1", "a=2", "b=x"]), st.integers(0, 4)), max_size=30))
def test_every_job_is_in_one_setup_whose_jobs_differ_only_in_their_seed(jobs):
    overrides = [[setting, f"seed={seed}"] for setting, seed in jobs]
    groups = group_by_setup(overrides)
    assert sorted(i for group in groups for i in group) == list(range(len(jobs)))
    for group in groups:
        assert group == sorted(group) and len({jobs[i][0] for i in group}) == 1
    assert len(groups) == len({setting for setting, _ in jobs})


def test_a_config_that_interpolates_the_seed_elsewhere_is_found():
    assert interpolates_seed(OmegaConf.create({"seed": 1, "mlflow": {"experiment": "e${seed}"}}))
    assert interpolates_seed(OmegaConf.create({"seed": 1, "x": ["${oc.select:seed,0}"]}))
    assert not interpolates_seed(OmegaConf.create({"seed": 1, "seeds": 3, "x": "${seeds}", "y": "seed"}))
    assert not interpolates_seed(OmegaConf.create({"seed": 1, "hydra": {"subdir": "${seed}"}}))


def test_each_jobs_seed_is_checked_and_every_bad_one_is_reported(make_cfg):
    setup = SetupJobs(make_cfg("seed=0"), [0, 1, 2], [0, 2**64, 3], [["seed=0"], [f"seed={2**64}"], ["seed=3"]])
    with pytest.raises(ConfigError, match=r"(?s)job 1: .*seed must be an integer in \[0, 2\^64\)"):
        plan_jobs([setup])
    jobs = plan_jobs([SetupJobs(setup.config, [0, 1], [0, 3], [["seed=0"], ["seed=3"]])])
    assert [job.agent.seed for job in jobs] == [0, 3] and [job.resolved["seed"] for job in jobs] == [0, 3]
    assert jobs[0].cfg is jobs[1].cfg and jobs[0].shared is jobs[1].shared  # one config, one spec
    assert jobs[0].config_hash != jobs[1].config_hash and jobs[1].params["seed"] == "3"


def setup_jobs(extra: list[str], seeds: list[int]) -> tuple[SetupJobs, FastSweepComposer]:
    loader = GlobalHydra.instance().config_loader()
    master = loader.load_configuration("train", ["train.episodes=4", "hydra.sweep.dir=sweep"], RunMode.MULTIRUN)
    composer = FastSweepComposer(loader)
    overrides = [[*extra, f"seed={seed}"] for seed in seeds]
    config = composer.take(master, overrides[0])
    return SetupJobs(config, list(range(len(seeds))), seeds, overrides), composer


@pytest.mark.parametrize(
    "extra",
    [
        ["replay.capacity=100"],
        ["replay.capacity=100", "hydra.sweep.subdir=${hydra.job.override_dirname}"],  # the seed in the dir name
        [f"mlflow.experiment=x{SEED_MARK}"],  # the placeholder's digits in the config: every job in full
    ],
)
def test_each_jobs_files_are_its_own_configs_yaml(extra):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        setup, composer = setup_jobs(extra, [3, 11, 7])
        configs = JobConfigs(setup, 5, composer.override_dirname)
        for k, seed in enumerate(setup.seeds):
            files = configs.files(k)
            config = configs.config(k)
            assert config.seed == seed and config.hydra.job.num == 5 + k
            assert f"seed={seed}" in config.hydra.overrides.task
            hydra_node = OmegaConf.masked_copy(config, "hydra")
            task = OmegaConf.masked_copy(config, [key for key in config if key != "hydra"])
            assert files["config.yaml"] == OmegaConf.to_yaml(task)
            assert files["hydra.yaml"] == OmegaConf.to_yaml(hydra_node)
            assert files["overrides.yaml"] == OmegaConf.to_yaml(config.hydra.overrides.task)
            assert files["output_dir"] == config.hydra.runtime.output_dir
        assert (configs.templates == {}) == (str(SEED_MARK) in extra[0])


def test_a_sweep_that_sets_no_seed_trains_each_job_with_the_configs_seed(tmp_path, tracking_uri):
    """Jobs without a ``seed=N`` override are setups of their own, with the seed their config holds."""
    from mlflow.tracking import MlflowClient

    command = [sys.executable, "-m", "src.train", "-m", "agent.batch_size=10,50", "train.episodes=2",
               f"hydra.sweep.dir={tmp_path / 'multirun'}"]  # fmt: skip
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking_uri}
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(command, cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    runs = client.search_runs([experiment], "tags.run_kind = 'job'")
    assert sorted((r.data.params["agent.batch_size"], r.data.params["seed"], r.info.status) for r in runs) == [
        ("10", "0", "FINISHED"),
        ("50", "0", "FINISHED"),
    ]
