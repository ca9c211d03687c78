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
from omegaconf import MISSING, DictConfig

# Samplers and pruners are config groups of ``_target_`` nodes, as in Hydra's own Optuna sweeper:
# ``hydra/sweeper/sampler=cmaes``, ``hydra.sweeper.sampler.n_startup_trials=5``, or any Optuna sampler
# by ``hydra.sweeper.sampler._target_=...``. A sampler's ``seed`` is offset by each worker's index in the
# study; the grid sampler's ``search_space`` is filled in from ``params``.
SAMPLERS = {
    "tpe": "optuna.samplers.TPESampler",
    "random": "optuna.samplers.RandomSampler",
    "nsga2": "optuna.samplers.NSGAIISampler",
    "cmaes": "optuna.samplers.CmaEsSampler",  # needs the cmaes package
    "gp": "optuna.samplers.GPSampler",  # needs torch
    "qmc": "optuna.samplers.QMCSampler",
    "grid": "optuna.samplers.GridSampler",
}
PRUNERS = {
    "none": {"_target_": "optuna.pruners.NopPruner"},
    "median": {"_target_": "optuna.pruners.MedianPruner", "n_startup_trials": 5},
    "percentile": {"_target_": "optuna.pruners.PercentilePruner", "percentile": 25.0, "n_startup_trials": 5},
    "hyperband": {"_target_": "optuna.pruners.HyperbandPruner"},
    "successive_halving": {"_target_": "optuna.pruners.SuccessiveHalvingPruner"},
    "threshold": {"_target_": "optuna.pruners.ThresholdPruner", "lower": 0.0},
}


@dataclass
class AutoConfirmConf:
    """``confirm.seeds=auto``: fresh seeds in batches until the winner against the runner-up is settled."""

    batch: int = 10  # fresh seeds added to every confirmed trial at each look
    cap: int = 100  # the fresh seeds at most
    alpha: float = 0.05  # the comparison's error, both directions together
    spending: str = "pocock"  # pocock, obrien_fleming or bonferroni (src.analysis.sequential)
    margin: float | None = None  # null: the objective's metrics' margins, weighted (src.analysis.verdicts.MARGINS)


@dataclass
class ConfirmConf:
    """After the study, its top trials trained again on fresh seeds (docs/optuna_confirm.md)."""

    enabled: bool = False  # on in hparams_search=stability
    top_k: int = 3  # the study's best trials to confirm
    # fresh seeds, each confirmed trial trains them all: those after the largest any trial trained; or auto
    seeds: Any = 30
    auto: AutoConfirmConf = field(default_factory=AutoConfirmConf)


@dataclass
class OptunaSweeperConf:
    _target_: str = "hydra_plugins.ddqn_stability.optuna_sweeper.OptunaSweeper"
    _recursive_: bool = False  # the sampler and pruner stay configs: the study makes them (worker seeds)
    defaults: list[Any] = field(default_factory=lambda: ["_self_", {"sampler": "tpe"}, {"pruner": "median"}])
    n_trials: int = 20  # trials added by this command; running it again adds as many more
    trials_per_batch: int = 10  # trials asked at once and trained together
    seeds_per_trial: int = 10
    storage: str | None = None  # null: sqlite:///./mlruns/optuna.db (the working folder)
    heartbeat_interval: int = 10  # s between a running trial's heartbeats (database storages)
    grace_period: int = 60  # s without a heartbeat after which a trial's worker counts as dead: failed and retried
    retries: int = 2  # times a dead worker's trial is queued again
    study_name: str = "stability"
    sampler: Any = MISSING  # a _target_ node: hydra/sweeper/sampler=tpe (default), random, nsga2, cmaes, gp, ...
    mode: str = "scalar"  # scalar: one weighted objective; multi: one objective per entry of directions
    # learning-aware stability (src.analysis.metrics.stable_gain); a config's weights merge into this dict
    weights: dict[str, float] = field(default_factory=lambda: {"stable_gain": 1.0})
    directions: dict[str, str] = field(
        default_factory=lambda: {
            "convergence_stability": "maximize",
            "experiment_stability": "maximize",
            "normalized_auc": "maximize",
        }
    )
    pruner: Any = MISSING  # a _target_ node: hydra/sweeper/pruner=median (default), none, hyperband, ... (scalar mode)
    prune_every: int = 10  # episodes per reported block of the intermediate objective
    params: dict[str, str] = field(default_factory=dict)
    confirm: ConfirmConf = field(default_factory=ConfirmConf)


for _name, _target in SAMPLERS.items():
    ConfigStore.instance().store(group="hydra/sweeper/sampler", name=_name, node={"_target_": _target, "seed": 0})
for _name, _node in PRUNERS.items():
    ConfigStore.instance().store(group="hydra/sweeper/pruner", name=_name, node=_node)
ConfigStore.instance().store(group="hydra/sweeper", name="optuna", node=OptunaSweeperConf)


class OptunaSweeper(Sweeper):
    def __init__(self, **settings: Any) -> None:
        from hydra_plugins.ddqn_stability._optuna import OptunaStudySweeper

        conf = OptunaSweeperConf(**{k: v for k, v in settings.items() if k not in ("_target_", "_recursive_")})
        self.study = OptunaStudySweeper(conf)

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.study.setup(hydra_context=hydra_context, task_function=task_function, config=config)

    def sweep(self, arguments: list[str]) -> Any:
        return self.study.sweep(arguments)
