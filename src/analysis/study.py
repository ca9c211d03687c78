"""Optuna studies: the objective of a trial's seeds, and pruning trials while their seeds train.

The Optuna sweeper hands a ``PruningPlan`` to the population launcher, which passes it to the driver.
Where a job belongs to a planned trial (its ``mlflow.parent_run_id`` is the trial's
run), ``TrialMonitor`` reports the trial's intermediate objective each time all of its seeds
have finished another block of episodes, and stops the seeds of a trial the pruner prunes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import optuna

from src.analysis import metrics, stats
from src.tracking.retries import retry

# the setup metric (src.analysis.tables.setup_metrics) behind each objective name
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
    from src.analysis.tables import setup_metrics

    return scalar_objective(setup_metrics(metrics.clip_to_bounds(curves, r_min, r_max)[0], r_min, r_max), weights)


def healthy_metrics(
    curves: Sequence[np.ndarray], diverged: Sequence[bool], r_min: float, r_max: float
) -> tuple[float, dict[str, float]] | None:
    """The setup metrics of the seeds that did not diverge (returns clipped to the bounds), and those seeds' share of
    all seeds: a trial's objective is that share times the objective of its metrics. None if every seed diverged."""
    from src.analysis.tables import setup_metrics

    healthy = [c for c, d in zip(curves, diverged, strict=True) if not d]
    if not healthy:
        return None
    values = setup_metrics(metrics.clip_to_bounds(np.stack(healthy), r_min, r_max)[0], r_min, r_max)
    return len(healthy) / len(curves), values


def seeds_objective(
    curves: Sequence[np.ndarray], diverged: Sequence[bool], r_min: float, r_max: float, weights: dict[str, float]
) -> float:
    """The scalar objective of these seeds: the share that did not diverge times ``scalar_objective`` of their
    metrics; NaN if all diverged."""
    healthy = healthy_metrics(curves, diverged, r_min, r_max)
    return math.nan if healthy is None else healthy[0] * scalar_objective(healthy[1], weights)


def seed_scores(
    curves: Sequence[np.ndarray], diverged: Sequence[bool], r_min: float, r_max: float, weights: dict[str, float]
) -> np.ndarray | None:
    """Each seed's own score, the objective of that seed alone (0 for a seed that diverged), whose mean is the
    objective when every weighted metric is a mean over seeds; None when one is a statistic of all seeds together
    (experiment stability): it has no per-seed score."""
    pairs = zip(curves, diverged, strict=True)
    scores = np.array([0.0 if d else seeds_objective([c], [d], r_min, r_max, weights) for c, d in pairs])
    return scores if np.isfinite(scores).all() else None


def has_seed_scores(weights: Mapping[str, float]) -> bool:
    """Whether an objective of these weights has a score per seed (``seed_scores``): no weight on a statistic of
    all seeds together."""
    return weights.get("experiment_stability", 0) == 0


def objective_margin(weights: Mapping[str, float], margins: Mapping[str, float]) -> float:
    """The equivalence margin of a weighted objective: its metrics' margins weighted as the objective weighs them."""
    missing = [name for name, w in weights.items() if w and name not in margins]
    if missing:
        raise ValueError(
            f"hydra.sweeper.confirm.margin: no default margin for {missing}; set it (a difference in the objective "
            "smaller than this counts as none)"
        )
    return sum(w * margins[name] for name, w in weights.items() if w) / sum(weights.values())


def objective_ci(
    curves: Sequence[np.ndarray],
    diverged: Sequence[bool],
    r_min: float,
    r_max: float,
    weights: dict[str, float],
    confidence: float = 0.95,
) -> tuple[float, float, float]:
    """The scalar objective of these seeds with a CI over the seeds: (value, low, high); NaN if all diverged.

    When every weighted metric is a mean over seeds (stable gain, s_conv, ...), the objective is the mean of
    each seed's own score (the weighted mean of its metrics; 0 for a seed that diverged), and the CI is Student's
    t interval of that mean over the seeds (``stats.t_interval``): seeds are independent draws, and at 3-10 seeds
    the percentile bootstrap covers well below its level (74 % at 3). A statistic of all seeds
    together (experiment stability) has no per-seed score and would pair a resampled seed with its own
    copy: then a jackknife over the seeds (``stats.jackknife_ci``), as ``setup_metrics`` does for it.
    """
    if len(curves) < 3:
        raise ValueError(f"a CI of the objective needs at least 3 seeds, got {len(curves)}")
    value = seeds_objective(curves, diverged, r_min, r_max, weights)
    if all(diverged):  # no objective, as for a trial whose seeds all diverged
        return value, math.nan, math.nan
    scores = seed_scores(curves, diverged, r_min, r_max, weights)
    if scores is not None:
        return value, *stats.t_interval(scores, confidence=confidence)

    def statistic(seeds: np.ndarray) -> float:  # the seeds' indices (as floats: jackknife_ci casts)
        kept = seeds.astype(int)
        return seeds_objective([curves[i] for i in kept], [diverged[i] for i in kept], r_min, r_max, weights)

    _, low, high = stats.jackknife_ci(np.arange(len(curves)), statistic, confidence)
    return value, float(low), float(high)


def fresh_seeds(used: Iterable[int], n: int) -> list[int]:
    """``n`` seeds that a study never used: those after the largest seed any of its trials trained."""
    if n < 3:
        raise ValueError(f"hydra.sweeper.confirm.seeds must be at least 3 (a CI over seeds), got {n}")
    start = max(used, default=-1) + 1
    return list(range(start, start + n))


def top_trials(scores: Mapping[int, float], k: int) -> list[int]:
    """The numbers of the ``k`` trials of highest score, best first; a tie goes to the earlier trial."""
    if k < 1:
        raise ValueError(f"hydra.sweeper.confirm.top_k must be at least 1, got {k}")
    return sorted(scores, key=lambda number: (-scores[number], number))[:k]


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
