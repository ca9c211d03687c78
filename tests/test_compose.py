"""The launcher's fast composition gives what Hydra's load_sweep_config gives."""

import gc

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.utils import JobReturn
from hydra.types import RunMode
from hypothesis import given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from hydra_plugins.ddqn_stability._compose import FastSweepComposer, install
from hydra_plugins.ddqn_stability._jobs import LazyJobReturn, to_yaml
from src.config.yaml_text import YamlCache
from src.execution.garbage_collector import objects_set_aside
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


VALUES = st.one_of(
    st.booleans(),
    st.integers(-3, 3),
    st.floats(allow_nan=False, width=32),
    st.text(alphabet="ab :#'\"\n-{}[]yes", max_size=12),
    st.none(),
)


@settings(max_examples=25, deadline=None)
@given(extras=st.lists(st.lists(VALUES, min_size=1, max_size=3), min_size=2, max_size=6))
def test_cached_job_files_are_omegaconfs_yaml(extras):
    """Jobs' .hydra texts from the entry cache equal OmegaConf.to_yaml, whatever the entries seen before
    (True, 1 and 1.0; strings YAML must quote or fold)."""
    cache = YamlCache(to_yaml, variants=3)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("train", ["train.episodes=4"], RunMode.MULTIRUN)
        fast = FastSweepComposer(loader)
        for seed, values in enumerate(extras):
            extra = "[" + ",".join(repr(v) if isinstance(v, str) else str(v).lower() for v in values) + "]"
            nested = f"{{a: {{b: {extra}, c: {{d: {values[-1]!r}}}}}, e: {values[0]!r}}}"
            overrides = [f"seed={seed % 2}", f"+extra={extra}", f"+flag={values[0]!r}", f"+nested={nested}"]
            config = fast.load_sweep_config(master, overrides)
            full = OmegaConf.to_container(config, resolve=False, enum_to_str=True)
            hydra_node = full.pop("hydra")
            task = OmegaConf.masked_copy(config, [k for k in config if k != "hydra"])
            assert cache.entries(full) == OmegaConf.to_yaml(task)
            assert "hydra:\n" + cache.entries(hydra_node, ("hydra",)) == OmegaConf.to_yaml(
                OmegaConf.masked_copy(config, "hydra")
            )


@pytest.mark.parametrize("key", ["k" * 200, "yes", 1, "a: b", "null", "x\ny", 1.5, True])
def test_cached_nested_mappings_are_omegaconfs_yaml(key):
    """A nested mapping's entries are cached one by one under its key's line, whatever YAML makes of the key (a
    long key or a multi-line one is written as a complex key: that mapping is one entry)."""
    cache = YamlCache(to_yaml, variants=2)
    for value in range(4):
        mapping = {"top": {key: {"x": value, "y": {"z": [value]}}, "w": 1}, key: {"v": value}}
        assert cache.text(mapping) == to_yaml(mapping)


def test_the_sweepers_check_composes_each_setup_once():
    """BasicSweeper composes each job to check it: a job that differs from a checked one only in its seed is
    checked by setting its seed on that one's config, which gives what composing it gives (but for the hydra
    node's bookkeeping, which the check throws away)."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("train", ["train.episodes=4"], RunMode.MULTIRUN)
        hydras = loader.load_sweep_config
        composer = install(loader)
        assert install(loader) is composer
        for seed in (3, 4, 5):  # as validate_batch_is_legal calls it
            checked = loader.load_sweep_config(master, ["replay.capacity=100", f"seed={seed}"])
            expected = hydras(master, ["replay.capacity=100", f"seed={seed}"])
            task = [k for k in expected if k != "hydra"]  # the check sets no hydra bookkeeping: nobody reads it
            assert OmegaConf.to_container(OmegaConf.masked_copy(checked, task)) == OmegaConf.to_container(
                OmegaConf.masked_copy(expected, task)
            )
        assert len(composer.probes) == 1
        with pytest.raises(Exception, match="seed"):
            loader.load_sweep_config(master, ["replay.capacity=100", "seed=-x"])  # not a plain seed: composed


def test_a_jobs_return_makes_its_task_config_when_read():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["seed=4"], return_hydra_config=True)
    ret = LazyJobReturn(hydra_cfg=cfg)
    assert ret._cfg is None
    task = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    assert OmegaConf.to_container(ret.cfg) == OmegaConf.to_container(task)
    assert "hydra" not in ret.cfg and ret.cfg is ret.cfg
    ret.cfg = "set"
    assert ret.cfg == "set" and JobReturn(cfg="x").cfg == "x"


def test_objects_are_set_aside_from_the_collector_until_the_block_ends():
    """``objects_set_aside`` leaves the objects alive out of the garbage collector's passes (``gc.freeze``) and
    gives everything back when its block ends, raised or not."""
    gc.unfreeze()
    with pytest.raises(RuntimeError), objects_set_aside():
        assert gc.get_freeze_count() > 0
        raise RuntimeError
    assert gc.get_freeze_count() == 0


@settings(max_examples=40, deadline=None)
@given(
    configs=st.lists(
        st.dictionaries(st.sampled_from("abc"), VALUES | st.dictionaries(st.sampled_from("xy"), VALUES), max_size=3),
        min_size=2,
        max_size=6,
    )
)
def test_a_runs_config_yaml_from_the_cache_is_yamls(configs):
    """A job run's config.yaml artifact comes from the entry cache, with PyYAML's safe dumper: the same text."""
    from src.execution.driver import CONFIG_YAML

    cache = YamlCache(CONFIG_YAML.dump, variants=2)
    for config in configs:
        assert cache.text(config) == CONFIG_YAML.dump(config)
