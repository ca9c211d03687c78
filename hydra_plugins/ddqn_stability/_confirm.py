"""``hydra.sweeper.confirm``: a study's top trials trained again on fresh seeds, against the winner's curse.

With few seeds a trial, the study's best is partly a lucky draw. After the study, its ``top_k``
complete trials are trained again, each on the same ``seeds`` fresh seeds (the seeds after the
largest any trial trained), all in one launch so the launcher trains them as one population. Each
confirmed trial is an MLflow run of kind ``confirmation`` (a child of the sweep run; its params are
the trial's; metrics its study value, its objective on the fresh seeds and the CI of
``src.analysis.study.objective_ci``), with its fresh seeds' job runs as children.

Resuming: a confirmation is identified by its study, trial, the trial's config and the fresh seeds
(tag ``confirm_id``); one that a FINISHED run already holds is read back, not trained again.
Several workers on one study: only the worker that finishes last confirms (``confirms``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import optuna
import pandas as pd

from src.analysis.study import fresh_seeds, objective_ci, top_trials
from src.tracking.connection import search_all
from src.tracking.credentials import redact
from src.tracking.provenance import base_tags
from src.tracking.run_schema import RunKind, Tag, runs_filter
from src.tracking.runs import Record, Tracker, summary_metrics
from src.tracking.sqlstore import NewRun
from src.tracking.sweep_runs import Sweep

log = logging.getLogger(__name__)
# A trial's user attr, set as it is told (one write): {"worker": the id of the sweeper that told it, "seeds": the
# seeds it trained, "arguments": the overrides every trial of its command had}
TOLD = "told"
FINISHED = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.FAIL)


@dataclass
class Confirmed:
    """One trial's confirmation: its study value and rank, and its objective on the fresh seeds with a CI."""

    trial: int
    study_rank: int
    study_value: float
    seeds: list[int]
    fresh_value: float  # NaN if every fresh seed diverged
    fresh_ci_low: float
    fresh_ci_high: float
    run_id: str
    reused: bool  # read back from a FINISHED run of an earlier command


def confirms(trials: list[optuna.trial.FrozenTrial], worker: str) -> bool:
    """Whether this worker confirms the study: no trial is running or waiting (no live worker will tell another),
    and the last trial told by any worker was told by this one. Every worker tells its trials before it asks
    this, so of workers that finish together exactly one sees itself last; a worker that told no trial (a rerun
    adding none) confirms when nothing runs. Trials failed for a dead worker carry no ``told`` and count not."""
    if any(t.state in (optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.WAITING) for t in trials):
        return False
    told = [t for t in trials if t.state in FINISHED and TOLD in t.user_attrs and t.datetime_complete]
    if not any(t.user_attrs[TOLD]["worker"] == worker for t in told):
        return True
    return max(told, key=lambda t: (t.datetime_complete, t.number)).user_attrs[TOLD]["worker"] == worker


def trial_score(trial: optuna.trial.FrozenTrial) -> float:
    """A trial's value to rank by: its objective, or in multi-objective mode the mean of its objectives (the
    best-params file picks the best of the Pareto front by their sum)."""
    return sum(trial.values) / len(trial.values)


def confirm_id(study: optuna.Study, storage: str, trial: optuna.trial.FrozenTrial, seeds: list[int]) -> str:
    identity = {
        "study": study.study_name,
        "storage": redact(storage),
        "trial": trial.number,
        "params": trial.params,
        "arguments": trial.user_attrs.get(TOLD, {}).get("arguments"),
        "seeds": seeds,
    }
    return hashlib.sha1(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()[:16]


class Confirmation:
    """The confirmation stage of one worker's study (``OptunaStudySweeper``)."""

    def __init__(self, sweeper: Any, tracker: Tracker, sweep: Sweep | None) -> None:
        self.sweeper, self.tracker, self.sweep = sweeper, tracker, sweep
        self.conf = sweeper.settings.confirm

    def run(self, study: optuna.Study, arguments: list[str], job_idx: int) -> list[Confirmed] | None:
        """Confirm the study's top trials; None when this worker leaves it to another or no trial is complete."""
        start = time.perf_counter()
        with warnings.catch_warnings():  # heartbeats are experimental in Optuna 5
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)  # a dead worker's trials: failed (and queued again)
        trials = study.get_trials(deepcopy=False)
        if not confirms(trials, self.sweeper.worker):
            log.info("confirmation left to the study's last worker (trials still running, or told after ours)")
            return None
        complete = {t.number: t for t in trials if t.state == optuna.trial.TrialState.COMPLETE}
        if not complete:
            return None
        top = [complete[n] for n in top_trials({n: trial_score(t) for n, t in complete.items()}, self.conf.top_k)]
        per_trial = self.sweeper.settings.seeds_per_trial
        used = (s for t in trials for s in t.user_attrs.get(TOLD, {}).get("seeds", range(per_trial)))
        seeds = fresh_seeds(used, self.conf.seeds)
        ids = {t.number: confirm_id(study, self.sweeper.storage, t, seeds) for t in top}
        done = self._finished(list(ids.values()))
        todo = [t for t in top if ids[t.number] not in done]
        log.info(
            "confirming trials %s of study %s on %d fresh seeds %d-%d (%d read back from finished runs)",
            [t.number for t in top], study.study_name, len(seeds), seeds[0], seeds[-1], len(top) - len(todo),
        )  # fmt: skip
        trained = self._train(study, todo, ids, seeds, arguments, job_idx, top)
        results = [  # a confirmation read back takes the trial's rank in the study as it is now
            replace(done[ids[t.number]], study_rank=k, study_value=trial_score(t))
            if ids[t.number] in done
            else trained[t.number]
            for k, t in enumerate(top, start=1)
        ]
        for c in results:
            log.info(
                "trial %d: study %.4f (rank %d), fresh seeds %.4f [%.4f, %.4f]",
                c.trial, c.study_value, c.study_rank, c.fresh_value, c.fresh_ci_low, c.fresh_ci_high,
            )  # fmt: skip
        log.info("confirmation took %.1fs", time.perf_counter() - start)
        return results

    def _finished(self, ids: list[str]) -> dict[str, Confirmed]:
        """{confirm id: its confirmation} of the FINISHED confirmation runs with these ids (the earliest of each)."""
        found: dict[str, Confirmed] = {}
        wanted = runs_filter(RunKind.CONFIRMATION, status="FINISHED", study_name=self.sweeper.settings.study_name)
        runs = search_all(self.tracker.client, self.tracker.experiment_id, wanted)
        for run in sorted(runs, key=lambda r: r.info.start_time):
            key, m = run.data.tags.get(Tag.CONFIRM_ID), run.data.metrics
            if key in ids and key not in found:
                first, last = (int(s) for s in run.data.tags[Tag.CONFIRM_SEEDS].split("-"))
                found[key] = Confirmed(
                    int(run.data.tags[Tag.TRIAL_NUMBER]), int(m["study_rank"]), m["study_value"],
                    list(range(first, last + 1)), m["fresh_value"], m["fresh_ci_low"], m["fresh_ci_high"],
                    run.info.run_id, reused=True,
                )  # fmt: skip
        return found

    def _train(self, study, todo, ids, seeds, arguments, job_idx, top) -> dict[int, Confirmed]:
        """Train the trials' fresh seeds in one launch and record each trial's confirmation run."""
        if not todo:
            return {}
        s = self.sweeper.settings
        rank = {t.number: k for k, t in enumerate(top, start=1)}
        runs = self.tracker.open([self._run(study, t, ids[t.number], seeds) for t in todo])
        jobs = [
            [
                *t.user_attrs.get(TOLD, {}).get("arguments", arguments),
                *(f"{k}={v}" for k, v in t.params.items()),
                f"seed={seed}",
                f"mlflow.parent_run_id={run_id}",
            ]
            for t, run_id in zip(todo, runs, strict=True)
            for seed in seeds
        ]
        returns = self.sweeper.launcher.launch(jobs, initial_job_idx=job_idx)
        weights = dict(s.weights) if s.mode == "scalar" else dict.fromkeys(s.directions, 1.0)
        out, records, failed = {}, {}, []
        for n, (t, run_id) in enumerate(zip(todo, runs, strict=True)):
            mine = returns[n * len(seeds) : (n + 1) * len(seeds)]
            outcome = self.sweeper._objective(mine)
            if outcome is None:
                failed.append(run_id)
                value = low = high = float("nan")
            else:
                cfg, results = mine[0].cfg, [r.return_value for r in mine]
                curves = [r.episode_return for r in results]
                diverged = [bool(r.summary.get("diverged_at_episode")) for r in results]
                value, low, high = objective_ci(curves, diverged, cfg.env.r_min, cfg.env.r_max, weights)
            out[t.number] = Confirmed(
                t.number, rank[t.number], trial_score(t), seeds, value, low, high, run_id, reused=False
            )
            if outcome is not None:
                values = {"study_value": trial_score(t), "study_rank": rank[t.number], "fresh_value": value,
                          "fresh_ci_low": low, "fresh_ci_high": high}  # fmt: skip
                records[run_id] = Record(metrics=summary_metrics(values | outcome[1]))
        self.tracker.finish(records)
        self.tracker.fail(failed)
        return out

    def _run(self, study: optuna.Study, trial: optuna.trial.FrozenTrial, key: str, seeds: list[int]) -> NewRun:
        tags = base_tags(
            RunKind.CONFIRMATION,
            trial_number=str(trial.number),
            study_name=study.study_name,
            study_storage=self.sweeper.storage,
            confirm_id=key,
            confirm_seeds=f"{seeds[0]}-{seeds[-1]}",
        )
        if self.sweep is not None:
            tags |= self.sweep.child_tags()
        return NewRun(f"confirm-trial-{trial.number}", tags, {k: str(v) for k, v in trial.params.items()})


def winner(results: list[Confirmed]) -> Confirmed | None:
    """The confirmed winner: the best objective on the fresh seeds (a tie: the better study rank)."""
    valid = [c for c in results if math.isfinite(c.fresh_value)]  # NaN: every fresh seed diverged
    return min(valid, key=lambda c: (-c.fresh_value, c.study_rank), default=None)


def write_table(results: list[Confirmed], path: Path) -> None:
    """``confirmation.csv``: one row per confirmed trial, the winner marked."""
    best = winner(results)
    rows = [
        {
            "trial": c.trial,
            "study_rank": c.study_rank,
            "study_value": c.study_value,
            "fresh_value": c.fresh_value,
            "fresh_ci_low": c.fresh_ci_low,
            "fresh_ci_high": c.fresh_ci_high,
            "fresh_seeds": f"{c.seeds[0]}-{c.seeds[-1]}",
            "confirmed_winner": best is not None and c.trial == best.trial,
            "run_id": c.run_id,
        }
        for c in results
    ]
    pd.DataFrame(rows).to_csv(path, index=False)
