"""The config layer: the schema types every key, the config check and the engines apply the same rules, and the
plan's fast ``${for_env:...}`` equals OmegaConf's resolver."""

import itertools
import pickle
from dataclasses import replace

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from hypothesis import given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf, open_dict, read_write

from src.config.check import KEYS, SPEC_KEY, ConfigError, agent_spec, shared_spec, validate
from src.config.containers import copied, plain
from src.config.schema import settle_for_env
from src.engine.spec import AgentSpec, SharedSpec, check_specs
from src.execution.plan import resolved_job
from tests.conftest import CONF


def test_the_schema_types_every_key_of_the_composed_config(make_cfg):
    """Every leaf of the default config and of each preset is a schema key (a network's keys are its module's)."""
    for overrides in [(), ("env=acrobot",), ("exploration=epsilon_greedy",), ("engine=torch", "agent/network=dueling")]:
        job = resolved_job(make_cfg(*overrides))
        leaves = {f"{group}.{key}" for group, node in job.items() if isinstance(node, dict) for key in node}
        leaves |= {key for key, node in job.items() if not isinstance(node, dict)}
        assert leaves == set(KEYS), leaves ^ set(KEYS)
    assert set(SPEC_KEY) == set(SharedSpec.__dataclass_fields__) | set(AgentSpec.__dataclass_fields__)


@pytest.mark.parametrize("preset", ["cartpole", "cartpole_v1", "acrobot", "mountaincar", "lunarlander"])
@pytest.mark.parametrize("env_id", [None, "CartPole-v0", "Acrobot-v1", "TestRanged-v0"])
def test_settled_for_env_equals_the_resolver(make_cfg, preset, env_id):
    cfg = make_cfg(f"env={preset}", *([f"env.id={env_id}"] if env_id else []))
    expected = OmegaConf.to_container(cfg.env, resolve=True)
    settle_for_env(cfg.env)
    assert OmegaConf.to_container(cfg.env, resolve=False) == expected


VALUES = {
    "capacity": st.integers(-2, 3),
    "batch_size": st.integers(-1, 4),
    "fit_batch_size": st.one_of(st.none(), st.integers(-1, 3)),
    "lr": st.sampled_from([0.001, 0.0, -1.0, float("nan"), float("inf")]),
    "gamma": st.sampled_from([0.0, 0.99, 1.0, 1.5, -0.1]),
    "target_sync_episodes": st.integers(-1, 2),
    "explore_start": st.sampled_from([10.0, 1.0, 0.5, 0.0, -1.0]),
    "explore_end": st.sampled_from([0.1, 0.0, 1.0, 2.0]),
    "explore_schedule": st.sampled_from(["exponential", "linear", "cosine"]),
    "loss": st.sampled_from(["mse", "huber", "l1"]),
    "seed": st.sampled_from([0, 2**64 - 1, 2**64, -1]),
}


@settings(max_examples=80, deadline=None)
@given(
    changes=st.fixed_dictionaries({}, optional=VALUES),
    exploration=st.sampled_from(["boltzmann", "epsilon_greedy"]),
    with_replacement=st.booleans(),
    episodes=st.integers(1, 3),
)
def test_the_config_check_and_the_engines_agree(changes, exploration, with_replacement, episodes):
    """A config the check accepts is one the engines train, and the other way round: both apply the spec
    fields' rules. Built from specs, so no Hydra composition is needed."""
    shared = SharedSpec(exploration=exploration, sample_with_replacement=with_replacement, episodes=episodes)
    agent = replace(AgentSpec(), **changes)
    job: dict = {"env": {"id": "CartPole-v0", "r_min": 0.0, "r_max": 200.0}, "engine": {"name": "native"}}
    for name, key in SPEC_KEY.items():
        spec = agent if name in AgentSpec.__dataclass_fields__ else shared
        value = getattr(spec, name)
        if name == "network":
            value = {"_target_": value.target, **{k: list(v) for k, v in value.kwargs}}
        group, _, leaf = key.rpartition(".")
        (job.setdefault(group, {}) if group else job)[leaf] = list(value) if isinstance(value, tuple) else value
    assert (shared_spec(job), agent_spec(job)) == (shared, agent)
    try:
        check_specs(shared, [agent])
        engines_accept = True
    except ValueError:
        engines_accept = False
    try:
        validate(job)
        config_accepts = True
    except ConfigError:
        config_accepts = False
    assert config_accepts == engines_accept


COMMANDS = {"train": [], "evaluate": ["run_id=abc"], "report": [], "reproduce": [], "beyond": [], "seeds": []}


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_names_the_store_with_the_same_keys(command):
    """``mlflow.tracking_uri``, ``mlflow.experiment`` and ``mlflow.server_patience`` (the mlflow group) mean the same
    in every command, and the commands that only read or write their own outputs leave Hydra's folders out."""
    store = ["mlflow.tracking_uri=sqlite:////tmp/elsewhere.db", "mlflow.experiment=mine", "mlflow.server_patience=9"]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(command, [*COMMANDS[command], *store], return_hydra_config=True)
        with pytest.raises(ConfigCompositionException):  # a key of no command is refused, not ignored
            compose(command, [*COMMANDS[command], "mlflow.tracking=x"])
    assert cfg.mlflow.tracking_uri == "sqlite:////tmp/elsewhere.db" and cfg.mlflow.experiment == "mine"
    assert cfg.mlflow.server_patience == 9
    if command != "train":
        assert set(cfg.mlflow) == {"tracking_uri", "experiment", "server_patience"}  # no key of train's logging
        assert cfg.hydra.run.dir == "." and cfg.hydra.output_subdir is None
        assert "file" not in cfg.hydra.job_logging.handlers


def test_the_report_keys_are_typed():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("report", ["sweep_id=abc", "out=elsewhere", "source.path=c.csv", "curves.r_min=-500"])
        assert (cfg.sweep_id, cfg.out, cfg.source.path, cfg.curves.r_min, cfg.curves.r_max) == (
            "abc", "elsewhere", "c.csv", -500.0, None
        )  # fmt: skip
        assert cfg.source.pattern is None  # the readers' own: CleanRL's fields, else DEFAULT_PATTERN
        with pytest.raises(ConfigCompositionException, match="curves.r_max"):
            compose("report", ["curves.r_max=high"])
        with pytest.raises(ConfigCompositionException, match="curves.points"):
            compose("report", ["curves.points=many"])
        beyond = compose("beyond", ["extra=['seed=range(3)','replay.capacity=150,500']", "trials=2"])
    assert list(beyond.extra) == ["seed=range(3)", "replay.capacity=150,500"] and beyond.trials == 2
    assert beyond.mlflow.experiment == "beyond" and beyond.out is None  # out=null: the project's docs/


PRESETS = [
    [],
    ["experiment=paper_grid"],
    ["hparams_search=stability"],
    ["env=acrobot"],
    ["env=lunarlander", "exploration=epsilon_greedy", "engine=torch"],
    ["env=mountaincar", "env.id=Acrobot-v1", "+extra={a: [1, '${seed}', null], b: ???}"],
]


@pytest.mark.parametrize("overrides", PRESETS)
def test_plain_containers_are_omegaconfs(overrides):
    """``plain`` reads OmegaConf's nodes directly: the same dicts and lists as ``OmegaConf.to_container``, resolved
    (where every value resolves) and not, on each preset's whole config with its hydra node."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides, return_hydra_config=True)
    assert plain(cfg) == OmegaConf.to_container(cfg, resolve=False, enum_to_str=True)
    for key in cfg:
        if key not in ("hydra", "extra"):  # the hydra node's runtime values resolve only in a running app
            assert plain(cfg[key] if OmegaConf.is_config(cfg[key]) else cfg._get_node(key), resolve=True) == (
                OmegaConf.to_container(cfg[key], resolve=True) if OmegaConf.is_config(cfg[key]) else cfg[key]
            )


LEAVES = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False), st.text(max_size=5), st.just("???")
)
TREES = st.recursive(
    LEAVES,
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text("abc", min_size=1, max_size=2), inner, max_size=3)
    ),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(tree=st.dictionaries(st.text("xyz", min_size=1, max_size=2), TREES, max_size=4))
def test_plain_containers_of_generated_configs_are_omegaconfs(tree):
    cfg = OmegaConf.create({**tree, "link": "${oc.select:x,7}", "nested": {"to": "${link}"}})
    assert plain(cfg) == OmegaConf.to_container(cfg, resolve=False, enum_to_str=True)
    assert plain(cfg, resolve=True) == OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


NODE_ATTRIBUTES = {"_content", "_val", "_metadata", "_parent", "_flags_cache", "enum_type", "fields"}


def nodes(node, parent=None):
    """Every node of a config with its parent, depth first."""
    yield node, parent
    content = node.__dict__.get("_content")
    children = content.values() if isinstance(content, dict) else content if isinstance(content, list) else ()
    for child in children:
        yield from nodes(child, node)


def assert_copies(original, copy):
    """``copy`` is ``original`` as a pickle round trip gives it: the same YAML, node types, metadata and flags;
    each node new, under its copied parent, with its own metadata; nothing but leaf values shared."""
    expected = pickle.loads(pickle.dumps(original))
    assert OmegaConf.to_yaml(copy) == OmegaConf.to_yaml(expected) and plain(copy) == plain(expected)
    pairs = list(zip(nodes(original), nodes(copy), nodes(expected), strict=True))
    for (node, _), (new, parent), (loaded, _) in pairs:
        assert set(node.__dict__) <= NODE_ATTRIBUTES, "OmegaConf's nodes changed: check containers.copied"
        assert type(new) is type(loaded) and new is not node and new._metadata is not node._metadata
        assert new._get_parent() is parent and new._metadata.flags is not node._metadata.flags
        assert new._metadata.resolver_cache is not node._metadata.resolver_cache
        assert new._metadata.__dict__ == node._metadata.__dict__
        assert new._metadata.flags == loaded._metadata.flags and new._metadata.key == loaded._metadata.key


@pytest.mark.parametrize("overrides", PRESETS)
def test_a_copied_config_is_a_pickle_round_trip(overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides, return_hydra_config=True)
    OmegaConf.set_readonly(cfg.hydra, True)
    copy = copied(cfg)
    assert_copies(cfg, copy)
    with open_dict(copy.hydra.job), read_write(copy.hydra.job):
        copy.hydra.job.num, copy.hydra.job.extra = 7, "x"
    copy.seed = 12
    job = plain(cfg.hydra.job)
    assert job["num"] != 7 and "extra" not in job and cfg.seed != 12
    OmegaConf.set_readonly(copy.hydra, False)
    assert OmegaConf.is_readonly(cfg.hydra.job) and not OmegaConf.is_readonly(copy.hydra.job)


def test_a_copied_config_keeps_the_resolvers_cache():
    """A cached resolver (Hydra's ``now``) gives a copy what it gave the original, as for a pickled one."""
    calls = itertools.count()
    OmegaConf.register_new_resolver("calls_cached", lambda: next(calls), use_cache=True, replace=True)
    cfg = OmegaConf.create({"first": "${calls_cached:}", "nested": {"value": "${calls_cached:}"}})
    assert cfg.first == 0 and cfg.nested.value == 0
    copy = copied(cfg)
    assert copy.first == 0 and copy.nested.value == 0 and pickle.loads(pickle.dumps(cfg)).first == 0
    copy._get_root()._metadata.resolver_cache.clear()
    assert copy.first == 1 and cfg.first == 0


@settings(max_examples=60, deadline=None)
@given(tree=st.dictionaries(st.text("xyz", min_size=1, max_size=2), TREES, max_size=4))
def test_copies_of_generated_configs_are_pickle_round_trips(tree):
    cfg = OmegaConf.create({**tree, "link": "${oc.select:x,7}", "nested": {"to": "${link}"}})
    assert_copies(cfg, copied(cfg))
    assert plain(copied(cfg), resolve=True) == plain(cfg, resolve=True)
