"""Optuna studies: the objective of a trial's seeds, and pruning trials while their seeds train.

The Optuna sweeper puts a ``PruningPlan`` in the environment (so forked and joblib workers
see it). Where a job belongs to a planned trial (its ``mlflow.parent_run_id`` is the trial's
run), ``TrialMonitor`` reports the trial's intermediate objective each time all of its seeds
have finished another block of episodes, and stops the seeds of a trial the pruner prunes.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import optuna

from src.analysis import metrics
from src.tracking.runs import retry

ENV = "DDQN_STABILITY_PRUNING"
# the setup metric (src.analysis.report.setup_metrics) behind each objective name
METRIC = {
    "convergence_stability": "convergence_stability_mean",
    "experiment_stability": "experiment_stability",
    "normalized_auc": "normalized_auc_mean",
    "learnings": "learnings_mean",
    "final_return": "final_return_mean",
    "stable_gain": "stable_gain_mean",
    "progress_retention": "progress_retention_mean",
}


def scalar_objective(values: dict[str, float], weights: dict[str, float]) -> float:
    """The weighted mean of the named setup metrics (each in [0, 1] for the defaults); NaN if one is missing."""
    if any(METRIC[name] not in values for name in weights):
        return float("nan")
    return sum(w * values[METRIC[name]] for name, w in weights.items()) / sum(weights.values())


def curves_objective(curves: np.ndarray, r_min: float, r_max: float, weights: dict[str, float]) -> float:
    from src.analysis.report import setup_metrics

    return scalar_objective(setup_metrics(metrics.clip_to_bounds(curves, r_min, r_max)[0], r_min, r_max), weights)


def make_pruner(config: dict) -> optuna.pruners.BasePruner:
    """An Optuna pruner from its ``_target_`` config (``hydra.sweeper.pruner``)."""
    return from_target(config, "hydra.sweeper.pruner")


def from_target(config: dict, key: str) -> Any:
    from hydra.utils import instantiate

    if "_target_" not in config:
        raise ValueError(f"{key} needs a _target_ (e.g. an optuna.samplers or optuna.pruners class), got {config}")
    try:
        return instantiate(config)
    except Exception as error:  # Hydra wraps the cause: keep the message short and name the key
        raise ValueError(f"{key}: cannot make {config['_target_']}: {error.__cause__ or error}") from error


@dataclass
class PruningPlan:
    storage: str
    study_name: str
    pruner: dict  # its _target_ config
    every: int  # episodes per reported block
    weights: dict[str, float]
    trials: dict[str, int] = field(default_factory=dict)  # trial run id -> Optuna trial id

    def install(self) -> None:
        os.environ[ENV] = json.dumps(asdict(self))

    @staticmethod
    def remove() -> None:
        os.environ.pop(ENV, None)

    @staticmethod
    def current() -> PruningPlan | None:
        raw = os.environ.get(ENV)
        return PruningPlan(**json.loads(raw)) if raw else None


class TrialMonitor:
    """A ``stop_early`` hook for one part's agents; ``trial_of[j]`` is agent j's trial run id (or None).

    Plain data until first asked, so it travels to a worker process with its part; the study is loaded there.
    """

    def __init__(self, plan: PruningPlan, trial_of: list[str | None], r_min: float, r_max: float) -> None:
        self.plan, self.trial_of, self.bounds = plan, trial_of, (r_min, r_max)
        self.study: optuna.Study | None = None
        self.members: dict[str, list[int]] = {}
        for j, run_id in enumerate(trial_of):
            if run_id in plan.trials:
                self.members.setdefault(run_id, []).append(j)
        self.returns: dict[int, np.ndarray] = {}
        self.reported: dict[str, int] = dict.fromkeys(self.members, 0)
        self.pruned: set[str] = set()

    def __call__(self, j: int, returns: np.ndarray) -> bool:
        run_id = self.trial_of[j]
        if run_id not in self.members:
            return False
        if run_id in self.pruned:
            return True
        self.returns[j] = returns
        seeds = self.members[run_id]
        block = min(len(self.returns.get(k, ())) for k in seeds) // self.plan.every
        if block <= self.reported[run_id]:
            return False
        self.reported[run_id] = block
        steps = block * self.plan.every
        if self.study is None:
            pruner = make_pruner(self.plan.pruner)
            self.study = optuna.load_study(study_name=self.plan.study_name, storage=self.plan.storage, pruner=pruner)
        trial = optuna.trial.Trial(self.study, self.plan.trials[run_id])
        curves = np.stack([self.returns[k][:steps] for k in seeds])
        retry(trial.report, curves_objective(curves, *self.bounds, self.plan.weights), steps)  # a restart waited out
        if retry(trial.should_prune):
            self.pruned.add(run_id)
            return True
        return False
