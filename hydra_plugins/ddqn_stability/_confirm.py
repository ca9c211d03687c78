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
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import optuna
import pandas as pd
from hydra.core.utils import JobStatus

from src.analysis.sequential import OPEN, Decision, Plan, method, paired_decision
from src.analysis.study import (
    fresh_seeds,
    has_seed_scores,
    objective_ci,
    objective_margin,
    seed_scores,
    top_trials,
)
from src.analysis.verdicts import MARGINS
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
COMPARISON = "comparison_"  # the prefix of a sequential confirmation's metrics of the winner against the runner-up
COMPARED = "confirm: winner - runner-up"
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


def confirm_id(
    study: optuna.Study, storage: str, trial: optuna.trial.FrozenTrial, seeds: list[int], design: dict | None = None
) -> str:
    """A confirmation's identity: its study, trial, the trial's params and overrides, the fresh seeds (with
    ``seeds=auto`` all it may use) and ``design`` (with ``seeds=auto``: the plan, the margin and the trials
    compared)."""
    identity = {
        "study": study.study_name,
        "storage": redact(storage),
        "trial": trial.number,
        "params": trial.params,
        "arguments": trial.user_attrs.get(TOLD, {}).get("arguments"),
        "seeds": seeds,
    } | ({"design": design} if design else {})
    return hashlib.sha1(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()[:16]


def sequential_plan(conf: Any) -> Plan | None:
    """The looks of ``confirm.seeds=auto`` (``confirm.auto``: batch, cap, alpha, spending), else None: a fixed
    number of fresh seeds."""
    if conf.seeds != "auto":
        return None
    a = conf.auto
    try:
        return Plan(batch=a.batch, cap=a.cap, alpha=a.alpha, spending=a.spending)
    except ValueError as error:
        raise ValueError(f"hydra.sweeper.confirm.auto: {str(error).removeprefix('seeds: ')}") from None


def check(settings: Any) -> None:
    """Bad confirmation settings fail when the sweeper is made, before any run exists."""
    conf = settings.confirm
    top_trials({}, conf.top_k)
    if (plan := sequential_plan(conf)) is None:
        if not isinstance(conf.seeds, int):
            raise ValueError(f"hydra.sweeper.confirm.seeds must be a number or auto, got {conf.seeds!r}")
        fresh_seeds((), conf.seeds)
        return
    if conf.top_k < 2:
        raise ValueError("hydra.sweeper.confirm.seeds=auto compares the study's best two trials: top_k must be >= 2")
    if settings.mode != "scalar" or not has_seed_scores(settings.weights):
        raise ValueError(
            "hydra.sweeper.confirm.seeds=auto pairs the two trials' scores seed by seed: it needs mode=scalar and "
            "weights without experiment_stability (a statistic of all seeds together has no score per seed)"
        )
    if plan.batch < 3:
        raise ValueError(f"hydra.sweeper.confirm.auto.batch must be at least 3 (a CI over seeds), got {plan.batch}")
    if conf.auto.margin is None:
        objective_margin(settings.weights, MARGINS)
    elif not conf.auto.margin > 0:
        raise ValueError(f"hydra.sweeper.confirm.auto.margin must be > 0, got {conf.auto.margin}")


def comparison_line(d: Decision | None, seeds: int) -> str:
    """The comparison's outcome at ``seeds`` fresh seeds in words, with its difference and repeated bounds."""
    if d is None:
        return "the winner against the runner-up: not compared (a job failed)"
    words = {"more": "the study's winner is better", "less": "the runner-up is better",
             "equivalent": f"no difference larger than {d.margin:g}", OPEN: "open"}  # fmt: skip
    return (
        f"winner - runner-up on the fresh seeds {d.estimate:+.4f} [{d.low:+.4f}, {d.high:+.4f}] ({d.method}): "
        f"{words[d.outcome]} at {seeds} fresh seeds"
    )


def comparison_values(d: Decision) -> dict[str, float]:
    """The comparison's numbers, named as the confirmation runs' metrics and confirmation.csv's columns are."""
    values = {"seeds": d.seeds or math.nan, "difference": d.estimate, "low": d.low, "high": d.high,
              "margin": d.margin, "stagewise_p": d.p, "median_unbiased": d.median_unbiased}  # fmt: skip
    return {COMPARISON + k: v for k, v in values.items()}


def seeds_of(job_returns: list) -> tuple[list, list[bool], float, float]:
    """A confirmed trial's completed jobs as its seeds' curves, which of them diverged, and the return bounds."""
    cfg, outcomes = job_returns[0].cfg, [r.return_value for r in job_returns]
    diverged = [bool(o.summary.get("diverged_at_episode")) for o in outcomes]
    return [o.episode_return for o in outcomes], diverged, cfg.env.r_min, cfg.env.r_max


class Confirmation:
    """The confirmation stage of one worker's study (``OptunaStudySweeper``). With ``confirm.seeds=auto`` the
    fresh seeds come in batches until the study's winner against its runner-up is decided or equivalent
    (``comparison``)."""

    def __init__(self, sweeper: Any, tracker: Tracker, sweep: Sweep | None) -> None:
        self.sweeper, self.tracker, self.sweep = sweeper, tracker, sweep
        self.conf = sweeper.settings.confirm
        self.plan = sequential_plan(self.conf)
        self.comparison: Decision | None = None  # seeds=auto: the winner against the runner-up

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
        seeds = fresh_seeds(used, self.conf.seeds if self.plan is None else self.plan.cap)
        design = None
        if self.plan is not None:
            if len(top) < 2:
                log.warning("confirm.seeds=auto compares the study's best two trials; it has %d complete", len(top))
                return None
            design = {"plan": asdict(self.plan), "margin": self.margin(), "compared": [t.number for t in top[:2]]}
        ids = {t.number: confirm_id(study, self.sweeper.storage, t, seeds, design) for t in top}
        done = self._finished(list(ids.values()))
        if self.plan is None:  # each trial on its own
            todo = [t for t in top if ids[t.number] not in done]
        else:  # the comparison pairs the trials' seeds: all read back, or all trained
            todo = [] if all(i in done for i in ids.values()) else top
        log.info(
            "confirming trials %s of study %s on %s fresh seeds from %d (%d read back from finished runs)",
            [t.number for t in top], study.study_name, len(seeds) if self.plan is None else f"up to {len(seeds)}",
            seeds[0], len(top) - len(todo),
        )  # fmt: skip
        trained = self._train(study, todo, ids, seeds, arguments, job_idx, top)
        results = [  # a confirmation read back takes the trial's rank in the study as it is now
            trained[t.number]
            if t.number in trained
            else replace(done[ids[t.number]], study_rank=k, study_value=trial_score(t))
            for k, t in enumerate(top, start=1)
        ]
        if self.plan is not None and not todo:
            self.comparison = self._read_comparison(results[0].run_id)
        for c in results:
            log.info(
                "trial %d: study %.4f (rank %d), fresh seeds %.4f [%.4f, %.4f]",
                c.trial, c.study_value, c.study_rank, c.fresh_value, c.fresh_ci_low, c.fresh_ci_high,
            )  # fmt: skip
        if self.comparison is not None:
            log.info("%s", comparison_line(self.comparison, len(results[0].seeds)))
        log.info("confirmation took %.1fs", time.perf_counter() - start)
        return results

    def margin(self) -> float:
        """The comparison's equivalence margin: ``confirm.auto.margin``, else the objective's metrics' margins."""
        given = self.conf.auto.margin
        return float(given) if given is not None else objective_margin(self.sweeper.settings.weights, MARGINS)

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

    def _read_comparison(self, run_id: str) -> Decision:
        """The comparison a finished sequential confirmation recorded on its winner's run."""
        run = self.tracker.client.get_run(run_id)
        m = {k.removeprefix(COMPARISON): v for k, v in run.data.metrics.items() if k.startswith(COMPARISON)}
        assert self.plan is not None
        seeds = int(m["seeds"]) if run.data.tags[Tag.COMPARISON] != OPEN else None
        return Decision(
            COMPARED, run.data.tags[Tag.COMPARISON], seeds, m["difference"], m["low"], m["high"],
            method(self.plan, "the comparison"), m["margin"], m.get("stagewise_p", math.nan),
            m.get("median_unbiased", math.nan),
        )  # fmt: skip

    def _train(self, study, todo, ids, seeds, arguments, job_idx, top) -> dict[int, Confirmed]:
        """Train the trials' fresh seeds (in one launch; with ``seeds=auto``, one launch per batch until the
        comparison is settled) and record each trial's confirmation run."""
        if not todo:
            return {}
        rank = {t.number: k for k, t in enumerate(top, start=1)}
        runs = self.tracker.open([self._run(study, t, ids[t.number]) for t in todo])
        if self.plan is None:
            returns = self._launch(todo, runs, seeds, job_idx, arguments)
        else:
            returns = {t.number: [] for t in todo}
            for look in range(1, self.plan.looks + 1):
                batch = seeds[self.plan.seeds_at(look - 1) : self.plan.seeds_at(look)]
                for number, more in self._launch(todo, runs, batch, job_idx, arguments).items():
                    returns[number] += more
                job_idx += len(todo) * len(batch)
                self.comparison = self._compare(todo[0], todo[1], returns)
                line = comparison_line(self.comparison, len(returns[todo[0].number]))
                log.info("confirm.seeds=auto, look %d of %d: %s", look, self.plan.looks, line)
                if self.comparison is None or self.comparison.decided:
                    break
            seeds = seeds[: len(returns[todo[0].number])]
        weights = self._weights()
        out, records, failed = {}, {}, []
        for t, run_id in zip(todo, runs, strict=True):
            mine = returns[t.number]
            outcome = self.sweeper._objective(mine)
            if outcome is None:
                failed.append(run_id)
                value = low = high = float("nan")
            else:
                value, low, high = objective_ci(*seeds_of(mine), weights)
            out[t.number] = Confirmed(
                t.number, rank[t.number], trial_score(t), seeds, value, low, high, run_id, reused=False
            )
            self.tracker.set_tags(run_id, {Tag.CONFIRM_SEEDS: f"{seeds[0]}-{seeds[-1]}"})
            if outcome is not None:
                values = {"study_value": trial_score(t), "study_rank": rank[t.number], "fresh_value": value,
                          "fresh_ci_low": low, "fresh_ci_high": high}  # fmt: skip
                records[run_id] = Record(metrics=summary_metrics(values | outcome[1] | self._comparison_metrics()))
                if self.comparison is not None:
                    self.tracker.set_tags(run_id, {Tag.COMPARISON: self.comparison.outcome})
        self.tracker.finish(records)
        self.tracker.fail(failed)
        return out

    def _weights(self) -> dict[str, float]:
        s = self.sweeper.settings
        return dict(s.weights) if s.mode == "scalar" else dict.fromkeys(s.directions, 1.0)

    def _launch(self, todo, runs, seeds, job_idx, arguments) -> dict[int, list]:
        """{trial number: its seeds' JobReturns}: the trials' jobs on ``seeds``, in one launch."""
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
        return {t.number: list(returns[n * len(seeds) : (n + 1) * len(seeds)]) for n, t in enumerate(todo)}

    def _compare(
        self, winner: optuna.trial.FrozenTrial, runner_up: optuna.trial.FrozenTrial, returns: dict
    ) -> Decision | None:
        """The study's winner against its runner-up on the fresh seeds so far: each seed's score (``seed_scores``)
        paired by seed, decided by the plan's looks (``paired_decision``); None if a job failed."""
        assert self.plan is not None
        scores = []
        for trial in (winner, runner_up):
            mine = returns[trial.number]
            if any(r.status != JobStatus.COMPLETED for r in mine):
                log.warning("confirm.seeds=auto: a job of trial %d failed; the comparison stops", trial.number)
                return None
            found = seed_scores(*seeds_of(mine), self._weights())
            assert found is not None  # has_seed_scores, checked when the sweeper was made
            scores.append(found)
        return paired_decision(COMPARED, scores[0] - scores[1], self.plan, self.margin())

    def _comparison_metrics(self) -> dict[str, float]:
        if self.comparison is None:
            return {}
        return {k: v for k, v in comparison_values(self.comparison).items() if math.isfinite(v)}

    def _run(self, study: optuna.Study, trial: optuna.trial.FrozenTrial, key: str) -> NewRun:
        tags = base_tags(
            RunKind.CONFIRMATION,
            trial_number=str(trial.number),
            study_name=study.study_name,
            study_storage=self.sweeper.storage,
            confirm_id=key,
        )
        if self.sweep is not None:
            tags |= self.sweep.child_tags()
        return NewRun(f"confirm-trial-{trial.number}", tags, {k: str(v) for k, v in trial.params.items()})


def winner(results: list[Confirmed]) -> Confirmed | None:
    """The confirmed winner: the best objective on the fresh seeds (a tie: the better study rank)."""
    valid = [c for c in results if math.isfinite(c.fresh_value)]  # NaN: every fresh seed diverged
    return min(valid, key=lambda c: (-c.fresh_value, c.study_rank), default=None)


def write_table(results: list[Confirmed], path: Path, comparison: Decision | None = None) -> None:
    """``confirmation.csv``: one row per confirmed trial, the winner marked; with ``confirm.seeds=auto`` the
    comparison of the winner against the runner-up on the first two rows (its outcome, difference, repeated
    bounds, the seeds it took, its stage-wise p and median-unbiased difference)."""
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
    table = pd.DataFrame(rows)
    if comparison is not None:
        columns = {"comparison": comparison.outcome} | comparison_values(comparison)
        for name, value in columns.items():
            table.loc[table["study_rank"] <= 2, name] = value
    table.to_csv(path, index=False)
