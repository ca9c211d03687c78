"""The engine interface: what a population shares, what each agent may vary, and what an agent's training gives.

Both engines (``native``: the C kernels; ``torch``: PyTorch over stacked per-agent parameters) take these
specs and return ``AgentResult``s, with the same semantics and the same random streams.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

MLP = "src.engine.networks.MLP"  # the network the native kernels implement
ENGINES = ("native", "torch")
ENV_BACKENDS = ("gymnasium", "envpool")  # what steps the envs (src.engine.envs)
LOSSES = ("mse", "huber")
FIT_TARGETS = ("minibatch", "chunk")
EXPLORATIONS = ("boltzmann", "epsilon_greedy")
SCHEDULES = ("exponential", "linear")


def is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Allowed:
    """The values a setting accepts: a test, and the words for them. Stated once, on the spec field (or the
    config key) it belongs to, for the config check and the engines alike."""

    text: str
    test: Callable[[Any], bool]

    def accepts(self, value: Any) -> bool:
        try:
            return bool(self.test(value))
        except (TypeError, ValueError):
            return False


def one_of(*values: Any) -> Allowed:
    return Allowed(" or ".join(map(repr, values)), lambda v: v in values)


BOOLEAN = Allowed("true or false", lambda v: isinstance(v, bool))
COUNT = Allowed("an integer >= 1", lambda v: is_int(v) and v >= 1)
OPTIONAL_COUNT = Allowed("null or an integer >= 1", lambda v: v is None or (is_int(v) and v >= 1))
POSITIVE = Allowed("a number > 0", lambda v: is_number(v) and v > 0)
NUMBER = Allowed("a number", is_number)


def allowed(rule: Allowed, default: Any) -> Any:
    """A spec field with its allowed values."""
    return field(default=default, metadata={"allowed": rule})


@dataclass(frozen=True)
class NetworkSpec:
    """A torch module class (``target``, an importable path) and its keyword arguments besides the sizes:
    the network is ``target(obs_size=..., n_actions=..., **kwargs)``."""

    target: str = MLP
    kwargs: tuple[tuple[str, Any], ...] = (("hidden_sizes", (16, 16)),)

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        return tuple(dict(self.kwargs).get("hidden_sizes", ()))


@dataclass(frozen=True)
class SharedSpec:
    """What every member of one population shares."""

    env_id: str = allowed(Allowed("a gymnasium environment id", lambda v: isinstance(v, str) and v), "CartPole-v0")
    max_episode_steps: int | None = allowed(OPTIONAL_COUNT, None)  # None: the env's registered limit
    env_backend: str = allowed(one_of(*ENV_BACKENDS), "gymnasium")
    network: NetworkSpec = field(default_factory=NetworkSpec)
    episodes: int = allowed(
        Allowed("an integer >= 2 (stability needs two episodes)", lambda v: is_int(v) and v >= 2), 50
    )
    exploration: str = allowed(one_of(*EXPLORATIONS), "boltzmann")
    sample_with_replacement: bool = allowed(BOOLEAN, True)
    adam_betas: tuple[float, float] = allowed(
        Allowed("two numbers in [0, 1)", lambda v: len(v) == 2 and all(is_number(b) and 0 <= b < 1 for b in v)),
        (0.9, 0.999),
    )
    adam_eps: float = allowed(POSITIVE, 1e-7)  # Keras' default
    engine: str = allowed(one_of(*ENGINES), "native")
    # torch's device ("cpu", "cuda", "cuda:1", ...); the native engine runs on the CPU
    device: str = allowed(Allowed("auto, cpu, cuda or another torch device", lambda v: isinstance(v, str) and v), "cpu")


@dataclass(frozen=True)
class AgentSpec:
    """What may differ between members of one population."""

    seed: int = allowed(Allowed("an integer in [0, 2^64)", lambda v: is_int(v) and 0 <= v < 2**64), 0)
    capacity: int = allowed(COUNT, 500)
    batch_size: int = allowed(COUNT, 10)
    fit_batch_size: int | None = allowed(OPTIONAL_COUNT, 32)  # None: one Adam step on the whole minibatch
    lr: float = allowed(POSITIVE, 0.001)
    gamma: float = allowed(Allowed("a number in [0, 1]", lambda v: is_number(v) and 0 <= v <= 1), 0.99)
    target_sync_episodes: int = allowed(COUNT, 10)
    explore_start: float = allowed(NUMBER, 10.0)  # temperature (Boltzmann) or epsilon; ranges: exploration_problems
    explore_end: float = allowed(NUMBER, 0.1)
    explore_schedule: str = allowed(one_of(*SCHEDULES), "exponential")
    truncation_as_terminal: bool = allowed(BOOLEAN, False)
    double: bool = allowed(BOOLEAN, True)  # True: the Double DQN target (eq. 3); False: DQN's max_a Q_target(s', a)
    loss: str = allowed(one_of(*LOSSES), "mse")  # Keras' MSE, or "huber" (Keras' Huber, delta 1)
    # targets predicted once before the first Adam step, or again before each "chunk"
    fit_targets: str = allowed(one_of(*FIT_TARGETS), "minibatch")

    @property
    def fit_steps(self) -> int:
        """Adam steps per environment step: Keras' fit splits the minibatch into chunks of fit_batch_size."""
        return 1 if self.fit_batch_size is None else math.ceil(self.batch_size / self.fit_batch_size)


@dataclass
class AgentResult:
    """Per-episode curves of one agent (index = episode - 1), and its final online network."""

    episode_return: NDArray[np.float64]
    episode_length: NDArray[np.float64]
    loss: NDArray[np.float64]  # mean minibatch loss of the episode's Adam steps
    exploration: NDArray[np.float64]  # temperature or epsilon of the episode
    mean_max_q: NDArray[np.float64]  # mean over the episode's states of max_a Q(s, a)
    grad_steps: NDArray[np.float64]  # Adam steps taken in the episode
    env_steps: int = 0  # all environment steps, memory prefill and reset steps included
    weights: dict[str, NDArray[np.float32]] = field(default_factory=dict)  # state_dict of the network's module


CURVES = ("episode_return", "episode_length", "loss", "exploration", "mean_max_q", "grad_steps")


@dataclass(frozen=True)
class Problem:
    """A value the engines cannot train: ``message`` names other fields as ``{field}``, so that each layer can
    say it in its own names (the config check says ``replay.capacity`` for ``capacity``)."""

    field: str
    value: Any
    message: str  # what the field must be

    def say(self, names: Callable[[str], str] = str) -> str:
        fields_named = {f: names(f) for f in SPEC_FIELDS}
        return f"{names(self.field)} must be {self.message.format_map(fields_named)}, got {self.value!r}"


SPEC_FIELDS = tuple(f.name for spec in (SharedSpec, AgentSpec) for f in fields(spec))


def field_problems(spec: SharedSpec | AgentSpec) -> list[Problem]:
    """Each field's value against its allowed values."""
    return [
        Problem(f.name, getattr(spec, f.name), rule.text)
        for f in fields(spec)
        if (rule := f.metadata.get("allowed")) is not None and not rule.accepts(getattr(spec, f.name))
    ]


def exploration_problems(shared: SharedSpec, agent: AgentSpec) -> list[Problem]:
    """A temperature, or an epsilon annealed in log space, must be > 0; a linear epsilon may reach 0 (greedy)."""
    if shared.exploration == "boltzmann":
        rule = POSITIVE.test, "a temperature > 0"
    elif agent.explore_schedule == "exponential":
        rule = (lambda v: 0 < v <= 1), "an epsilon in (0, 1] for the exponential schedule"
    else:
        rule = (lambda v: 0 <= v <= 1), "an epsilon in [0, 1]"
    values = {"explore_start": agent.explore_start, "explore_end": agent.explore_end}
    return [Problem(name, v, rule[1]) for name, v in values.items() if is_number(v) and not rule[0](v)]


def shared_problems(shared: SharedSpec) -> list[Problem]:
    """What the engines cannot train in a population's shared spec."""
    problems = field_problems(shared)
    if shared.engine == "native" and shared.network.target != MLP:
        why = f"torch for {shared.network.target}: use engine=torch (the native kernels implement {MLP} only)"
        problems.append(Problem("engine", shared.engine, why))
    hidden = shared.network.hidden_sizes
    if shared.network.target == MLP and not (hidden and all(is_int(h) and h >= 1 for h in hidden)):
        problems.append(Problem("network.hidden_sizes", list(hidden), "a non-empty list of integers >= 1"))
    return problems


def agent_problems(shared: SharedSpec, agent: AgentSpec) -> list[Problem]:
    """What the engines cannot train in one agent of the population."""
    problems = field_problems(agent)
    sizes = (agent.batch_size, agent.capacity)
    if shared.sample_with_replacement is False and all(map(is_int, sizes)) and sizes[0] > sizes[1]:
        limit = f"<= {{capacity}} ({agent.capacity}) when {{sample_with_replacement}}=false"
        problems.append(Problem("batch_size", agent.batch_size, limit))
    return problems + exploration_problems(shared, agent)


def check_specs(shared: SharedSpec, agents: Sequence[AgentSpec]) -> None:
    """Raise ValueError for specs the engines cannot train (the kernels index memory without bounds checks,
    so nothing else may reach them)."""
    problems = [p.say() for p in shared_problems(shared)] if agents else ["no agents"]
    problems += [f"agent {i}: {p.say()}" for i, agent in enumerate(agents) for p in agent_problems(shared, agent)]
    if problems:
        raise ValueError("cannot train this population: " + "; ".join(problems))


def exploration_schedule(spec: AgentSpec, episodes: int) -> NDArray[np.float64]:
    """Temperature (or epsilon) per episode, annealed from explore_start to explore_end."""
    fraction = np.arange(episodes) / max(episodes - 1, 1)
    start, end = spec.explore_start, spec.explore_end
    if spec.explore_schedule == "exponential":
        return start * (end / start) ** fraction
    return start + (end - start) * fraction
