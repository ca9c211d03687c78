"""The structured-config schema of every command (``python -m src.train``, ``src.evaluate``, ``src.report``, ...).

Every public key is typed here, so Hydra refuses a value of the wrong type when it composes the config.
A key's allowed values are stated once: on the engine spec field it feeds (``feeds``, ``src.engine.spec``),
or, for keys no engine reads, here (``checked``). ``src.config.check`` applies both before any run exists.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Optional

import yaml
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf, open_dict, read_write

from src.engine.spec import ENGINES, ENV_BACKENDS, NUMBER, Allowed, one_of


def feeds(spec_field: str, own: Allowed | None = None) -> Any:
    """A key whose value becomes the engine spec's ``spec_field`` (and whose allowed values are that field's,
    unless the config accepts more: ``own``)."""
    return field(default=MISSING, metadata={"spec": spec_field, "allowed": own})


def checked(rule: Allowed) -> Any:
    """A key no engine reads, with its allowed values."""
    return field(default=MISSING, metadata={"allowed": rule})


@dataclass
class EnvConfig:
    id: str = feeds("env_id")
    max_episode_steps: Optional[int] = feeds("max_episode_steps")  # noqa: UP045 (OmegaConf reads Optional)
    # the least and greatest return of an episode (eqs. 5 and 8); null: the env's own, where it defines them
    r_min: Optional[float] = checked(Allowed("a number", lambda v: v is None or NUMBER.accepts(v)))  # noqa: UP045
    r_max: Optional[float] = checked(Allowed("a number", lambda v: v is None or NUMBER.accepts(v)))  # noqa: UP045
    truncation_as_terminal: bool = feeds("truncation_as_terminal")
    # what steps the envs; the plan replaces auto by the backend that runs (src.engine.envs.resolve_env_backend)
    backend: str = feeds("env_backend", own=one_of("auto", *ENV_BACKENDS))


@dataclass
class AgentConfig:
    # a torch module's _target_ and its keyword arguments (checked by building it)
    network: dict[str, Any] = field(default_factory=dict, metadata={"spec": "network"})
    batch_size: int = feeds("batch_size")
    fit_batch_size: Optional[int] = feeds("fit_batch_size")  # noqa: UP045
    fit_targets: str = feeds("fit_targets")
    lr: float = feeds("lr")
    adam_betas: list[float] = feeds("adam_betas")
    adam_eps: float = feeds("adam_eps")
    gamma: float = feeds("gamma")
    target_sync_episodes: int = feeds("target_sync_episodes")
    double: bool = feeds("double")
    loss: str = feeds("loss")


@dataclass
class ReplayConfig:
    capacity: int = feeds("capacity")
    with_replacement: bool = feeds("sample_with_replacement")


@dataclass
class ExplorationConfig:
    kind: str = feeds("exploration")
    start: float = feeds("explore_start")
    end: float = feeds("explore_end")
    schedule: str = feeds("explore_schedule")


@dataclass
class EngineConfig:
    name: str = feeds("engine", own=one_of("auto", *ENGINES))  # the plan replaces auto by the engine that runs
    device: str = feeds("device")


@dataclass
class MlflowStore:
    """The ``mlflow`` group (``conf/mlflow/``): the store and experiment every command reads and writes."""

    tracking_uri: Optional[str] = None  # noqa: UP045
    experiment: str = MISSING
    server_patience: float = MISSING  # s to wait for an unreachable store, then stop


@dataclass
class MlflowConfig(MlflowStore):
    """What ``python -m src.train`` logs, beside the store. The defaults are here, below every config file of the
    defaults list, so that a preset (e.g. ``experiment=paper_grid``) or the command line overrides them."""

    log_curve_png: bool = True  # the learning-curve figure of each run
    log_agent: bool = True  # the final online network (agent/state_dict.pt), for python -m src.evaluate
    parent_run_id: Optional[str] = None  # noqa: UP045 (set by the Optuna sweeper: a trial's seed runs are its children)
    # a multirun resumes the sweep run of the same command (finished jobs are skipped); false: a fresh replicate,
    # a new sweep run that trains every job again
    resume: bool = True
    # a sweep run's lease (s): its driver renews it every third of this, and a rerun on any host ends a RUNNING
    # sweep run whose lease has lapsed (its driver died)
    lease_seconds: float = 60.0


@dataclass
class TrainLength:
    episodes: int = feeds("episodes")


@dataclass
class TrainConfig:
    """``python -m src.train``: the defaults list of ``conf/train.yaml`` fills it."""

    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    engine: EngineConfig = field(default_factory=EngineConfig)
    mlflow: MlflowConfig = field(default_factory=MlflowConfig)
    seed: int = feeds("seed")
    train: TrainLength = field(default_factory=TrainLength)


@dataclass
class EvaluateConfig:
    """``python -m src.evaluate`` (``conf/evaluate.yaml``)."""

    run_id: str = MISSING
    episodes: int = MISSING
    seed: int = MISSING
    video: bool = False
    video_episodes: int = MISSING
    mlflow: MlflowStore = field(default_factory=MlflowStore)


@dataclass
class SourceInput:
    """Runs another tool trained, for ``python -m src.report`` instead of a sweep (``src.sources.read``)."""

    kind: Optional[str] = None  # noqa: UP045
    path: Any = MISSING  # a file or folder, or a list of them
    experiment: Optional[str] = None  # noqa: UP045
    runs: list[str] = field(default_factory=list)
    filter: str = MISSING
    metric: Optional[str] = None  # noqa: UP045
    seed: str = MISSING
    setup: list[str] = field(default_factory=list)
    pattern: Optional[str] = None  # noqa: UP045
    run_column: str = MISSING
    step_column: str = MISSING
    import_runs: bool = MISSING


@dataclass
class CurvesInput:
    """How the curves of runs another tool trained are aligned and bounded (``src.analysis.aligned``)."""

    axis: Optional[str] = None  # noqa: UP045
    points: Optional[int] = None  # noqa: UP045
    min_fraction: Optional[float] = None  # noqa: UP045
    r_min: Optional[float] = None  # noqa: UP045
    r_max: Optional[float] = None  # noqa: UP045
    env_id: Optional[str] = None  # noqa: UP045


@dataclass
class ReportConfig:
    """``python -m src.report`` (``conf/report.yaml``)."""

    mlflow: MlflowStore = field(default_factory=MlflowStore)
    sweep_id: Optional[str] = None  # noqa: UP045
    out: str = MISSING
    source: SourceInput = field(default_factory=SourceInput)
    curves: CurvesInput = field(default_factory=CurvesInput)
    margins: dict[str, float] = field(default_factory=dict)  # metric -> equivalence margin (conf/margins/)


@dataclass
class DocumentConfig:
    """A generated document: the store of its sweeps, its folder."""

    mlflow: MlflowStore = field(default_factory=MlflowStore)
    out: Optional[str] = None  # noqa: UP045


@dataclass
class ReproduceConfig(DocumentConfig):
    """``python -m src.reproduce`` (``conf/reproduce.yaml``): and the overrides added to every sweep."""

    extra: list[str] = field(default_factory=list)


@dataclass
class BeyondConfig(ReproduceConfig):
    """``python -m src.beyond`` (``conf/beyond.yaml``)."""

    study_extra: list[str] = field(default_factory=list)
    trials: int = MISSING
    random_episodes: int = MISSING


@dataclass
class SeedsConfig(ReproduceConfig):
    """``python -m src.seeds`` (``conf/seeds.yaml``)."""

    seeds: int = MISSING
    set_size: int = MISSING
    sweeps: list[str] = MISSING
    auto: bool = MISSING
    study: bool = MISSING


@dataclass
class SeedsAutoConfig(ReproduceConfig):
    """``python -m src.seeds_auto`` (``conf/seeds_auto.yaml``)."""

    orders: int = MISSING
    seed: int = MISSING


def leaves(schema: type, prefix: str = "") -> dict[str, Any]:
    """Each leaf key of a schema (dotted) and its dataclass field."""
    out = {}
    for f in fields(schema):
        kind = f.default_factory if is_dataclass(f.default_factory) else None
        out |= leaves(kind, f"{prefix}{f.name}.") if kind else {f"{prefix}{f.name}": f}
    return out


def for_env(env_id: str, value: Any, *, _parent_: Any) -> Any:
    """``${for_env:ID,VALUE}``: VALUE while this env node's id is ID, else null. A preset's bounds and episode
    limit so stay with its env: with ``env.id`` changed alone they are null (the env's own, or a clear stop),
    while a value set on the command line is kept as given."""
    return value if _parent_.get("id") == env_id else None


FOR_ENV = re.compile(r"\$\{for_env:([^,{}]+),([^,{}]+)\}")


@functools.lru_cache(maxsize=256)
def _yaml_value(text: str) -> Any:
    """A ``for_env`` value's text parsed, once per text (a grid settles the same few in every job; the config
    copies what it is given, so the value handed out is never changed)."""
    return yaml.safe_load(text)


def settle_for_env(env: DictConfig) -> None:
    """Replace each ``${for_env:ID,VALUE}`` of an env node by what the resolver gives, without OmegaConf's
    grammar parser (about 1 ms an interpolation: seconds for a 760-job grid). Tested equal to the resolver."""
    raw = OmegaConf.to_container(env, resolve=False)
    settled = {}
    for key, value in raw.items():
        match = FOR_ENV.fullmatch(value) if isinstance(value, str) else None
        if match:
            settled[key] = _yaml_value(match[2]) if raw.get("id") == match[1] else None
    with read_write(env), open_dict(env):
        for key, value in settled.items():
            env[key] = value


def register() -> None:
    """Put the schemas into Hydra's ConfigStore (``train_schema``, ``evaluate_schema``, ``report_schema``, ...: the
    first entries of the commands' defaults lists) and the ``for_env`` resolver into OmegaConf."""
    store = ConfigStore.instance()
    store.store(name="train_schema", node=TrainConfig)
    store.store(name="evaluate_schema", node=EvaluateConfig)
    store.store(name="report_schema", node=ReportConfig)
    store.store(name="reproduce_schema", node=ReproduceConfig)
    store.store(name="beyond_schema", node=BeyondConfig)
    store.store(name="seeds_schema", node=SeedsConfig)
    store.store(name="seeds_auto_schema", node=SeedsAutoConfig)
    OmegaConf.register_new_resolver("for_env", for_env, replace=True)
