"""The launcher's fast composition gives what Hydra's load_sweep_config gives."""

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.types import RunMode
from omegaconf import OmegaConf

from hydra_plugins.ddqn_stability._compose import FastSweepComposer
from hydra_plugins.ddqn_stability._jobs import to_yaml
from tests.conftest import CONF


def test_fast_composition_equals_hydras():
    batch = [
        ["replay.capacity=100", "seed=0", "train.episodes=4"],
        ["replay.capacity=150", "seed=1", "train.episodes=4"],
        ["exploration=epsilon_greedy", "exploration.end=0.05", "seed=2", "train.episodes=4"],
        ["exploration=epsilon_greedy", "exploration.end=0.2", "seed=3", "train.episodes=4"],
    ]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("train", ["train.episodes=4"], RunMode.MULTIRUN)
        fast = FastSweepComposer(loader)
        configs = [fast.load_sweep_config(master, overrides) for overrides in batch]
        for overrides, config in zip(batch, configs, strict=True):
            expected = loader.load_sweep_config(master, overrides)
            assert OmegaConf.to_container(config) == OmegaConf.to_container(expected)
        assert len(fast.templates) == 2  # one composition per config-group choice
    assert configs[2].exploration.kind == "epsilon_greedy" and configs[2].exploration.end == 0.05
    assert configs[1].replay.capacity == 150 and configs[0].exploration.kind == "boltzmann"


def test_job_files_are_omegaconfs_yaml():
    """The population launcher writes each job's .hydra files with a faster emitter: the same text as Hydra's."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(
            config_name="train",
            overrides=["experiment=paper_grid", "env.id='yes: true # no'", "+extra=[1,'null',1e-7,'']"],
            return_hydra_config=True,
        )
    hydra_node = OmegaConf.masked_copy(cfg, "hydra")
    task = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    for node in (hydra_node, task, cfg.hydra.overrides.task):
        assert to_yaml(OmegaConf.to_container(node, resolve=False, enum_to_str=True)) == OmegaConf.to_yaml(node)
