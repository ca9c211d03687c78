"""The launcher's fast composition gives what Hydra's load_sweep_config gives."""

from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.types import RunMode
from omegaconf import OmegaConf

import src.train  # noqa: F401  registers the plugins
from hydra_plugins.ddqn_stability._compose import FastSweepComposer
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
