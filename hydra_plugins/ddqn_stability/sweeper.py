"""``hydra/sweeper=grid``: Hydra's basic sweeper, checking a batch's jobs with the fast composition.

The basic sweeper composes every job once just to check it can (70 ms a job here,
a minute for the paper's grid) before the launcher composes them again.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

from hydra_plugins.ddqn_stability.compose import compose_sweep_jobs


@dataclass
class GridSweeperConf:
    _target_: str = "hydra_plugins.ddqn_stability.sweeper.GridSweeper"
    max_batch_size: int | None = None
    params: dict[str, str] | None = None


ConfigStore.instance().store(group="hydra/sweeper", name="grid", node=GridSweeperConf)


class GridSweeper(Sweeper):
    """Delegates to a BasicSweeper (Hydra's plugin scan reloads its module, so it is not subclassed)."""

    def __init__(self, max_batch_size: int | None = None, params: dict[str, str] | None = None) -> None:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

        self.basic = BasicSweeper(max_batch_size=max_batch_size, params=params)

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.basic.setup(hydra_context=hydra_context, task_function=task_function, config=config)
        self.basic.validate_batch_is_legal = self.validate_batch_is_legal

    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        compose_sweep_jobs(self.basic.hydra_context.config_loader, self.basic.config, batch, 0)

    def sweep(self, arguments: list[str]) -> Any:
        return self.basic.sweep(arguments)
