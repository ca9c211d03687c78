"""The contract between a launcher and a task function that trains many jobs at once.

A task function offers a batched path with ``@batched(batch_task)``. A launcher that finds one
(``batch_of``) calls ``batch_task(setups, hooks, backend, population_size, sweep, pruning)`` instead of the
task function per job (``sweep``: the sweep the jobs join; ``pruning``: an Optuna study's plan to prune its
trials), and keeps Hydra's per-job contract through ``hooks``: ``start(i)`` before job
i's agent starts training, ``end(i, value)`` once its run is recorded, with the value the task
function would have returned for it. Jobs that differ only in their seed come as one ``SetupJobs``:
one composed config for all of them (``group_by_setup`` finds them from their overrides), so the
task's work grows with setups, not jobs.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from src.config.containers import plain
from src.execution.backends import Backend

if TYPE_CHECKING:
    from src.analysis.study import PruningPlan
    from src.tracking.sweep_runs import Sweep


@dataclass
class JobOutcome:
    """A job's result, as its ``JobReturn.return_value`` carries it to callbacks and sweepers."""

    run_id: str
    params: dict[str, str]  # the flattened resolved config, as logged
    episode_return: np.ndarray  # the learning curve
    summary: dict[str, float]  # empty for a pruned job
    pruned: bool = False


@dataclass(frozen=True)
class SetupJobs:
    """Jobs that differ only in their seed: ``config`` is the first one's, composed (the others' seeds apply to
    its ``seed`` key alone); each job's index (Hydra's job order), seed and overrides."""

    config: DictConfig
    indices: Sequence[int]
    seeds: Sequence[int]
    overrides: Sequence[Sequence[str]]

    @staticmethod
    def alone(config: DictConfig, index: int = 0) -> SetupJobs:
        """One job, with its overrides from a launcher's sweep config, else from the running Hydra app."""
        if "hydra" in config:
            overrides = list(config.hydra.overrides.task)
        else:
            overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
        return SetupJobs(config, [index], [config.seed], [overrides])


def seed_override(overrides: Sequence[str]) -> int | None:
    """The seed that ``overrides`` set with a plain ``seed=N`` (N a decimal integer), else None."""
    seeds = [o[5:] for o in overrides if o.startswith("seed=")]
    if len(seeds) != 1 or not seeds[0].isdecimal() or str(int(seeds[0])) != seeds[0]:
        return None
    return int(seeds[0])


def without_seed(overrides: Sequence[str]) -> tuple[str, ...]:
    """A job's overrides but its ``seed=``: the same for every job of its setup."""
    return tuple(o for o in overrides if not o.startswith("seed="))


def group_by_setup(job_overrides: Sequence[Sequence[str]]) -> list[list[int]]:
    """The jobs' indices grouped by setup, in order of first appearance: jobs whose overrides are equal but for
    their plain ``seed=N`` (``seed_override``) share one; any other job is a setup of its own."""
    groups: dict[tuple, list[int]] = {}
    for index, overrides in enumerate(job_overrides):
        if seed_override(overrides) is None:
            groups[("job", index)] = [index]
        else:
            groups.setdefault(without_seed(overrides), []).append(index)
    return list(groups.values())


SEED_REFERENCE = re.compile(r"\$\{[^}]*\bseed\b")


def interpolates_seed(config: DictConfig) -> bool:
    """Whether a key of ``config`` other than ``seed`` (its hydra node aside) interpolates the seed: then its
    jobs cannot share one resolved config."""

    def strings(node: Any) -> Iterator[str]:
        if isinstance(node, dict):
            for value in node.values():
                yield from strings(value)
        elif isinstance(node, list):
            for value in node:
                yield from strings(value)
        elif isinstance(node, str):
            yield node

    return any(SEED_REFERENCE.search(text) for text in strings(plain(config, without=("hydra", "seed"))))


class JobHooks(Protocol):
    def start(self, index: int) -> None: ...

    def end(self, index: int, value: Any) -> None: ...


class BatchTask(Protocol):
    def __call__(
        self,
        setups: Sequence[SetupJobs],
        hooks: JobHooks,
        backend: Backend,
        population_size: int,
        sweep: Sweep | None,
        pruning: PruningPlan | None,
    ) -> None: ...


class NoHooks:
    """Hooks for a caller outside Hydra's launchers: keeps each job's value."""

    def __init__(self) -> None:
        self.values: dict[int, Any] = {}

    def start(self, index: int) -> None:
        pass

    def end(self, index: int, value: Any) -> None:
        self.values[index] = value


def batched(batch_task: BatchTask) -> Callable[[Callable], Callable]:
    """Decorate a task function (under ``@hydra.main``) with the batched path that trains many of its jobs at once."""

    def offer(task_function: Callable) -> Callable:
        task_function.batched = batch_task  # type: ignore[attr-defined]
        return task_function

    return offer


def batch_of(task_function: Callable) -> BatchTask | None:
    return getattr(task_function, "batched", None)
