"""The contract between a launcher and a task function that trains many jobs at once.

A task function offers a batched path with ``@batched(batch_task)``. A launcher that finds one
(``batch_of``) calls ``batch_task(configs, hooks, backend, population_size)`` instead of the task
function per job, and keeps Hydra's per-job contract through ``hooks``: ``start(i)`` before job
i's agent starts training, ``end(i, value)`` once its run is recorded, with the value the task
function would have returned for it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from omegaconf import DictConfig

from src.execution.backends import Backend


@dataclass
class JobOutcome:
    """A job's result, as its ``JobReturn.return_value`` carries it to callbacks and sweepers."""

    run_id: str
    params: dict[str, str]  # the flattened resolved config, as logged
    episode_return: np.ndarray  # the learning curve
    summary: dict[str, float]  # empty for a pruned job
    pruned: bool = False


class JobHooks(Protocol):
    def start(self, index: int) -> None: ...

    def end(self, index: int, value: Any) -> None: ...


class BatchTask(Protocol):
    def __call__(
        self, configs: Sequence[DictConfig], hooks: JobHooks, backend: Backend, population_size: int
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
