"""``hydra/sweeper=optuna``: an Optuna 5 study over the search space in ``hydra.sweeper.params``.

This module is what Hydra's plugin scan imports on every command, so it holds only the config and a
thin sweeper; the study itself (``_optuna.py``, with Optuna, MLflow and the analysis behind it) is
imported when the sweeper is made, as Hydra's own Optuna sweeper does.
"""

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig


@dataclass
class OptunaSweeperConf:
    _target_: str = "hydra_plugins.ddqn_stability.optuna_sweeper.OptunaSweeper"
    n_trials: int = 20  # trials added by this command; running it again adds as many more
    trials_per_batch: int = 10  # trials asked at once and trained together
    seeds_per_trial: int = 10
    storage: str | None = None  # null: sqlite:///./mlruns/optuna.db (the working folder)
    heartbeat_interval: int = 10  # s between a running trial's heartbeats (database storages)
    grace_period: int = 60  # s without a heartbeat after which a trial's worker counts as dead: failed and retried
    retries: int = 2  # times a dead worker's trial is queued again
    study_name: str = "stability"
    sampler: str = "tpe"  # tpe, nsga2 or random
    sampler_seed: int = 0
    mode: str = "scalar"  # scalar: one weighted objective; multi: one objective per entry of directions
    weights: dict[str, float] = field(
        default_factory=lambda: {"convergence_stability": 1.0, "experiment_stability": 1.0, "normalized_auc": 1.0}
    )
    directions: dict[str, str] = field(
        default_factory=lambda: {
            "convergence_stability": "maximize",
            "experiment_stability": "maximize",
            "normalized_auc": "maximize",
        }
    )
    pruner: str = "median"  # none, median, hyperband or threshold (scalar mode only)
    pruner_args: dict[str, Any] = field(default_factory=dict)  # keyword arguments of the pruner
    prune_every: int = 10  # episodes per reported block of the intermediate objective
    params: dict[str, str] = field(default_factory=dict)


ConfigStore.instance().store(group="hydra/sweeper", name="optuna", node=OptunaSweeperConf)


class OptunaSweeper(Sweeper):
    def __init__(self, **settings: Any) -> None:
        from hydra_plugins.ddqn_stability._optuna import OptunaStudySweeper

        conf = OptunaSweeperConf(**{k: v for k, v in settings.items() if k != "_target_"})
        self.study = OptunaStudySweeper(conf)

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.study.setup(hydra_context=hydra_context, task_function=task_function, config=config)

    def sweep(self, arguments: list[str]) -> Any:
        return self.study.sweep(arguments)
