"""Check a composed job config and turn it into the engine's specs (pure: a resolved config in, specs out)."""

from __future__ import annotations

from functools import cache
from typing import Any

from omegaconf import OmegaConf

from src.config.location import config_dir
from src.config.schema import TrainConfig, leaves
from src.engine.envs import check_env, check_env_backend
from src.engine.spec import AgentSpec, NetworkSpec, SharedSpec, agent_problems, shared_problems

KEYS = leaves(TrainConfig)  # dotted key -> its schema field
SPEC_KEY = {f.metadata["spec"]: key for key, f in KEYS.items() if "spec" in f.metadata}  # spec field -> key
AGENT_FIELDS = {name for name in SPEC_KEY if name in AgentSpec.__dataclass_fields__}


class ConfigError(ValueError):
    """An invalid config; the message names every offending key and its allowed values."""


def lookup(job: dict[str, Any], key: str) -> Any:
    node: Any = job
    for part in key.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node


def unknown_keys(node: dict[str, Any], prefix: str = "") -> list[str]:
    """Keys added with ``+key=value`` that the schema does not have (a network's keys are its module's)."""
    out = []
    for name, value in node.items():
        key = prefix + name
        if key not in KEYS and isinstance(value, dict) and any(k.startswith(f"{key}.") for k in KEYS):
            out += unknown_keys(value, f"{key}.")
        elif key not in KEYS:
            out.append(key)
    return out


def config_name(spec_field: str) -> str:
    """The config key of a spec field (``network.hidden_sizes`` -> ``agent.network.hidden_sizes``)."""
    head, _, rest = spec_field.partition(".")
    return SPEC_KEY.get(head, head) + (f".{rest}" if rest else "")


@cache
def env_presets() -> dict[str, tuple[str, float, float]]:
    """The env presets (``conf/env``): env id -> (preset name, r_min, r_max)."""
    presets = {}
    for path in sorted((p for p in (config_dir() / "env").iterdir() if p.name.endswith(".yaml")), key=str):
        with path.open() as file:
            preset = OmegaConf.to_container(OmegaConf.load(file), resolve=True)
        presets[preset["id"]] = (path.name.removesuffix(".yaml"), float(preset["r_min"]), float(preset["r_max"]))
    return presets


def bounds_problem(env_id: str) -> str:
    """Why an env's return bounds are missing, and what to set."""
    if env_id in env_presets():
        name, low, high = env_presets()[env_id]
        return (
            f"env.r_min and env.r_max: env.id={env_id} was changed alone, so the preset's return bounds do not "
            f"apply: use env={name} (bounds {low:g}, {high:g}, with its episode limit), or set env.r_min and env.r_max"
        )
    return (
        f"env.r_min and env.r_max: {env_id} has no preset in conf/env and does not define its reward range, "
        "so the least and greatest return of its episodes (eqs. 5 and 8) are unknown: set env.r_min and env.r_max"
    )


def validate(job: dict[str, Any]) -> tuple[SharedSpec, AgentSpec]:
    """The engine specs of a resolved job config; raise ConfigError, before anything is trained or tracked,
    naming each key whose value the trainer cannot use: keys with a rule of their own against it, then the
    specs the config becomes against theirs."""
    problems = [f"{key} is not a key of the config (src/config/schema.py)" for key in unknown_keys(job)]
    reported = set()
    for key, f in KEYS.items():
        rule, value = f.metadata.get("allowed"), lookup(job, key)
        if rule is not None and not rule.accepts(value):
            problems.append(f"{key} must be {rule.text}, got {value!r}")
            reported.add(key)
    shared, agent = shared_spec(job), agent_spec(job)
    problems += [
        p.say(config_name)
        for p in shared_problems(shared) + agent_problems(shared, agent)
        if config_name(p.field) not in reported
    ]
    env_id, r_min, r_max = lookup(job, "env.id"), lookup(job, "env.r_min"), lookup(job, "env.r_max")
    if isinstance(env_id, str) and env_id:  # else the spec check said what it must be
        try:
            check_env(env_id)
            if "env.backend" not in reported:
                check_env_backend(lookup(job, "env.backend"), env_id)
            if r_min is None or r_max is None:
                problems.append(bounds_problem(env_id))
        except ValueError as error:
            problems.append(str(error))
    if not {"env.r_min", "env.r_max"} & reported and None not in (r_min, r_max) and not r_max > r_min:
        problems.append(f"env.r_max must be a number > env.r_min ({r_min}), got {r_max!r}")
    if problems:
        raise ConfigError("invalid config:\n  " + "\n  ".join(problems))
    return shared, agent


def check_seed(seed: Any) -> None:
    """Raise ConfigError unless ``seed`` is a seed the engines take (a job's only setting apart from its setup's,
    which ``validate`` checked)."""
    rule = AgentSpec.__dataclass_fields__["seed"].metadata["allowed"]
    if not rule.accepts(seed):
        raise ConfigError(f"invalid config:\n  seed must be {rule.text}, got {seed!r}")


def _frozen(value: Any) -> Any:
    """Lists as tuples, dicts as sorted item tuples: hashable, so a spec can group a population."""
    if isinstance(value, list | tuple):
        return tuple(_frozen(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((k, _frozen(v)) for k, v in value.items()))
    return value


def network_spec(job: dict[str, Any]) -> NetworkSpec:
    """``agent.network``: its ``_target_`` and the module's other keyword arguments."""
    node = dict(lookup(job, "agent.network") or {})
    target = node.pop("_target_", None)
    return NetworkSpec(target=target, kwargs=tuple(sorted((k, _frozen(v)) for k, v in node.items())))


def _spec_values(job: dict[str, Any], agent: bool) -> dict[str, Any]:
    return {
        name: _frozen(lookup(job, key))
        for name, key in SPEC_KEY.items()
        if name != "network" and (name in AGENT_FIELDS) == agent
    }


def shared_spec(job: dict[str, Any]) -> SharedSpec:
    """The part of the config that members of one population must share."""
    return SharedSpec(network=network_spec(job), **_spec_values(job, agent=False))


def agent_spec(job: dict[str, Any]) -> AgentSpec:
    """The part of the config that may differ between members of one population."""
    return AgentSpec(**_spec_values(job, agent=True))
