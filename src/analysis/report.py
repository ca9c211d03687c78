"""Stability per setup, read back from the job runs in MLflow: setup runs, a CSV table and the paper's figures.

A setup is every param but the seed; the paper's figures 5-9 and 1-2 are drawn where the sweep has the grid
points they need.
"""

from __future__ import annotations

import functools
import logging
import operator
import re
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from mlflow.tracking import MlflowClient
from scipy import stats as scipy_stats

from src.analysis import metrics, stats
from src.analysis.figures import (
    factor_levels,
    learning_curves,
    learnings_vs_instability,
    replication_curves,
    stability_lines,
)
from src.analysis.panel import PER_RUN, Panel
from src.analysis.parallel import parallel_map
from src.analysis.replication import TARGETS, Reliability, reliability
from src.analysis.replication import table as reliability_table
from src.analysis.sequential import Decision, Plan, decide_jobs, sequential_columns, sequential_section
from src.analysis.verdicts import (
    ALPHA,
    CLAIM_1,
    CLAIM_2,
    FACTOR_PREFIX,
    MAX_LEVELS,
    PRIMARY_ALPHA,
    STABILITY,
    comparison_key,
    divergence_key,
    eta_key,
    most_key,
    ordered_levels,
    rank_key,
    report_verdicts,
)
from src.tracking.runs import Record, Tracker, retry, search_all, summary_metrics, ui_link
from src.tracking.schema import NAMED_ALWAYS, RunKind, Tag, run_name, runs_filter, setup_of, setup_params
from src.tracking.sqlstore import NewRun, metric_curves
from src.tracking.sweep import Sweep

log = logging.getLogger(__name__)
CURVE = "episode_return"


def _row(run_id: str, params: dict[str, str], returns: np.ndarray, summary: dict[str, float]) -> dict:
    return {
        "run_id": run_id,
        "seed": int(params["seed"]),
        "setup": setup_of(params),
        "params": setup_params(params),
        "returns": metrics.clip_to_bounds(returns, float(params["env.r_min"]), float(params["env.r_max"]))[0],
        "diverged": summary.get("diverged_at_episode", 0) > 0,
    }


def _number_or_text(value: str) -> tuple[int, float | str]:
    try:
        return 0, float(value)
    except ValueError:
        return 1, value


def _job_frame(rows: list[dict]) -> pd.DataFrame:
    """The job table in one order, whatever order its runs arrived in (workers finish in any order): by setup, its
    params compared as numbers where they are numbers, then by seed."""

    def order(row: dict) -> tuple:
        return tuple((k, _number_or_text(v)) for k, v in sorted(row["params"].items())), row["setup"], row["seed"]

    return pd.DataFrame(sorted(rows, key=order))


def outcome_table(outcomes: list) -> pd.DataFrame:
    """One row per job outcome (``src.train.JobOutcome``) of a sweep, as ``job_table`` reads them from MLflow."""
    return _job_frame([_row(o.run_id, o.params, o.episode_return, o.summary) for o in outcomes])


def job_table(client: MlflowClient, experiment_id: str, sweep_id: str) -> pd.DataFrame:
    """One row per FINISHED job run of the sweep: its params, setup key and return curve."""
    runs = search_all(client, experiment_id, runs_filter(RunKind.JOB, sweep_id, "FINISHED"))
    if not runs:
        raise ValueError(f"sweep {sweep_id} has no finished job runs in experiment {experiment_id}")
    curves = metric_curves(client, [r.info.run_id for r in runs], CURVE)
    return _job_frame([_row(r.info.run_id, r.data.params, curves[r.info.run_id], r.data.metrics) for r in runs])


def setup_metrics(curves: np.ndarray, r_min: float, r_max: float) -> dict[str, float]:
    """One setup's metrics over its seeds: the paper's (mean, std, 95 % CI) and Chan et al.'s (means over seeds).

    CIs: Student's t over seeds for per-seed metrics; a jackknife over seeds for the
    statistics of all runs together (experiment stability, dispersion and risk across runs), which
    needs 3 seeds.
    """
    n = curves.shape[1]
    per_seed = {
        "convergence_stability": [metrics.convergence_stability(c, r_min, r_max) for c in curves],
        "learnings": [metrics.learnings(c, r_min, r_max) for c in curves],
        "final_return": [metrics.final_return(c, r_min, r_max, last=min(5, n)) for c in curves],
        "normalized_auc": [metrics.normalized_auc(c, r_min, r_max) for c in curves],
        "stable_gain": [metrics.stable_gain(c, r_min, r_max) for c in curves],
        "progress_retention": [metrics.progress_retention(c, r_min, r_max) for c in curves],
        "dispersion_across_time": [
            metrics.dispersion_across_time(c, r_min, r_max, window=min(10, n - 1)) if n >= 3 else np.nan for c in curves
        ],
        "short_term_risk": [metrics.short_term_risk(c, r_min, r_max) for c in curves],
        "max_drawdown": [metrics.max_drawdown(c, r_min, r_max) for c in curves],
        "drawdown_risk": [metrics.drawdown_risk(c, r_min, r_max) for c in curves],
    }
    out: dict[str, float] = {"n_seeds": float(len(curves)), "mean_return": float(curves.mean())}
    for name, values in per_seed.items():
        values = np.asarray(values)
        out[f"{name}_mean"] = float(values.mean())
        out[f"{name}_std"] = float(values.std())
        if len(values) >= 2 and np.all(np.isfinite(values)):
            out[f"{name}_ci_low"], out[f"{name}_ci_high"] = stats.t_interval(values)
    out["convergence_stability_iqm"] = metrics.iqm(per_seed["convergence_stability"])
    across_runs = {  # statistics of all runs together: jackknife CIs over seeds
        "experiment_stability": lambda c: metrics.experiment_stability(c, r_min, r_max),
        "dispersion_across_runs": lambda c: float(metrics.dispersion_across_runs(c, r_min, r_max).mean()),
        "risk_across_runs": lambda c: metrics.risk_across_runs(c, r_min, r_max, last=min(5, n)),
    }
    if len(curves) >= 2:
        pairs = metrics.pairwise_experiment_stability(curves, r_min, r_max)
        out["experiment_stability_std"] = float(pairs.std())
        out |= {name: float(statistic(curves)) for name, statistic in across_runs.items()}
    if len(curves) >= 3:
        for name, statistic in across_runs.items():
            _, out[f"{name}_ci_low"], out[f"{name}_ci_high"] = stats.jackknife_ci(curves, statistic)
    return {k: v for k, v in out.items() if np.isfinite(v)}


def analyze(jobs: pd.DataFrame, r_min: float, r_max: float) -> pd.DataFrame:
    """setups x metrics from a job table (columns setup, seed, params, returns, optionally diverged). A diverged
    seed (non-finite loss or Q-values) is counted in ``n_diverged`` and left out of every metric: its flat
    returns would otherwise score as stable."""
    groups = [group for _, group in jobs.groupby("setup", sort=False)]
    return pd.DataFrame(parallel_map(functools.partial(_setup_row, r_min=r_min, r_max=r_max), groups))


def _setup_row(group: pd.DataFrame, r_min: float, r_max: float) -> dict:
    diverged = group["diverged"] if "diverged" in group else pd.Series(False, index=group.index)
    healthy = group[~diverged].sort_values("seed")
    seeds = ",".join(map(str, sorted(healthy["seed"])))
    values = setup_metrics(np.stack(healthy["returns"].to_list()), r_min, r_max) if len(healthy) else {}
    counts = {"n_seeds": float(len(healthy)), "n_diverged": float(diverged.sum())}
    if diverged.any():  # the rate over the setup's seeds, with its exact (Clopper-Pearson) 95 % CI
        rate = scipy_stats.binomtest(int(diverged.sum()), len(group))
        interval = rate.proportion_ci(0.95, method="exact")
        counts |= {"divergence_rate": rate.statistic, "divergence_rate_ci_low": interval.low}
        counts |= {"divergence_rate_ci_high": interval.high}
    return {"setup": group["setup"].iloc[0], **group["params"].iloc[0], **values, **counts, "seeds": seeds}


def assess(jobs: pd.DataFrame, r_min: float, r_max: float, seed: int = 0) -> list[Reliability]:
    """Every verdict of the report on the (healthy) job table, with its replication probability and seeds needed."""
    return reliability(Panel.from_jobs(jobs, r_min, r_max), report_verdicts, seed=seed)


def write_outputs(
    table: pd.DataFrame,
    jobs: pd.DataFrame,
    folder: Path,
    r_min: float,
    r_max: float,
    notes: Sequence[str] = (),
    skipped: pd.DataFrame | None = None,
    plan: Plan | None = None,
) -> tuple[list[Reliability], list[Decision]]:
    """setups.csv (tidy: the params that vary, and the metrics), runs.csv (each run's own metrics, and the runs
    ``skipped`` with the reason), verdicts.csv (every verdict with its replication probability and the seeds it
    needs), report.md (CIs and the verdicts, after the ``notes``), figures, drawn in parallel (power.png: each
    verdict's predicted replication by seeds; factor_<param>.png: each varied param's levels); the diverged runs are
    left out of the setups' metrics and the figures but their count and rate, and count at the worst value in the
    verdicts (``Panel.from_jobs``). With a ``plan`` (``seeds=auto``), the seeds at which
    each verdict was decided, or that it is open, in both. Returns the verdicts and the sequential decisions."""
    folder.mkdir(parents=True, exist_ok=True)
    params = list(jobs["params"].iloc[0])
    constant = [c for c in params if c not in NAMED_ALWAYS and table[c].nunique() == 1 and len(table) > 1]
    tidy = table.drop(columns=constant)
    tidy.to_csv(folder / "setups.csv", index=False)
    healthy = jobs[~jobs["diverged"]] if "diverged" in jobs else jobs
    run_table(healthy, [c for c in params if c not in constant], r_min, r_max, skipped).to_csv(
        folder / "runs.csv", index=False
    )
    found = assess(jobs, r_min, r_max)
    decisions = decide_jobs(jobs, plan) if plan is not None else []
    sequential_columns(reliability_table(found), decisions).to_csv(folder / "verdicts.csv", index=False)
    text = markdown_report(tidy, healthy, [c for c in params if c not in constant], r_min, r_max, found)
    if plan is not None:
        text += "\n" + "\n".join(sequential_section(decisions, plan, int(jobs["seed"].nunique())))
    notes = list(notes)
    if len(healthy) < len(jobs):
        notes.append(divergence_note(jobs, len(jobs) - len(healthy), found, r_min, r_max))
    if notes:
        text = text.replace("\n\n", "\n\n" + "\n\n".join(notes) + "\n\n", 1)
    (folder / "report.md").write_text(text)
    figures = [functools.partial(draw_figures, table, healthy, folder)]
    if found:
        curves = {r.verdict.key: r.curve for r in found if len(r.curve)}
        primary = {key for key in curves if not key.startswith(FACTOR_PREFIX)}
        seeds = int(jobs["seed"].nunique())
        figures.append(functools.partial(replication_curves, curves, seeds, folder / "power.png", primary))
        for factor in (k for k in params if k in tidy and tidy[k].astype(str).nunique() > 1):
            levels = level_estimates(found, factor, tidy)
            if len(levels):
                figures.append(functools.partial(factor_levels, factor, levels, folder / f"factor_{slug(factor)}.png"))
    parallel_map(operator.call, figures, per_worker=1)  # a second or so of matplotlib's each, on every CPU
    return found, decisions


def divergence_note(jobs: pd.DataFrame, diverged: int, found: list[Reliability], r_min: float, r_max: float) -> str:
    """What the report does with diverged runs, and which verdicts change where they are left out instead."""
    panel = Panel.from_jobs(jobs, r_min, r_max, diverged="drop") if not jobs["diverged"].all() else None
    dropped = report_verdicts(panel, panel.observed()) if panel else []
    outcome = {v.key: str(v.outcome[0]) for v in dropped if not v.descriptive}
    changed = [f"{r.verdict.key}: {r.outcome} -> {outcome[r.verdict.key]}" for r in found
               if r.verdict.key in outcome and outcome[r.verdict.key] != r.outcome]  # fmt: skip
    return (
        f"{diverged} runs diverged (a non-finite loss or Q-value). The setup table and the figures describe the "
        "other runs; every verdict counts a diverged run at each metric's worst value (stability and gain 0, "
        "return r_min, its pairs of eqs. 7-9 at 0), so that diverging never looks stable. Each setup's rate, with "
        "its exact 95 % CI, is in setups.csv (`divergence_rate`), and each factor's test of it below. Sensitivity, "
        "with the diverged runs left out instead: " + ("; ".join(changed) + "." if changed else "no verdict changes.")
    )


def slug(text: str) -> str:
    """``agent.lr`` -> ``agent_lr``: a name for files and MLflow keys."""
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def run_table(
    jobs: pd.DataFrame, params: list[str], r_min: float, r_max: float, skipped: pd.DataFrame | None
) -> pd.DataFrame:
    """One row per run: its setup, seed, the params that vary and its per-run metrics (eqs. 4-6, Appendix A,
    stable gain); then the runs left out, with the reason (column ``skipped``)."""
    rows = [
        {
            "run_id": job["run_id"],
            "setup": job["setup"],
            "seed": job["seed"],
            **{k: job["params"].get(k) for k in params},
            **{name: PER_RUN[name](np.asarray(job["returns"]), r_min, r_max) for name in PER_RUN},
            "points": len(job["returns"]),
        }
        for _, job in jobs.iterrows()
    ]
    runs = pd.DataFrame(rows)
    if skipped is not None and len(skipped):
        runs = pd.concat([runs, skipped.rename(columns={"run": "run_id", "reason": "skipped"})], ignore_index=True)
    return runs


def sweep_metrics(found: list[Reliability], decisions: Sequence[Decision] = ()) -> dict[str, float]:
    """The sweep run's metrics: each verdict's replication probability and the seeds it needs (MLflow keys); with
    ``seeds=auto``, the seeds at which each verdict was decided (``decided_at_seeds/``), or 1 under ``open/``."""
    values = {}
    for r in found:
        key = slug(r.verdict.key)
        if not r.verdict.descriptive:
            values[f"replication/{key}"] = r.replication
        for target, n in r.needed.items():
            if n is not None:
                values[f"seeds_needed_{target:g}/{key}"] = float(n)
    for d in decisions:
        values[f"decided_at_seeds/{slug(d.key)}" if d.decided else f"open/{slug(d.key)}"] = float(d.seeds or 1)
    return values


def report(
    tracker: Tracker,
    sweep: Sweep,
    out_dir: str | None = None,
    jobs: pd.DataFrame | None = None,
    plan: Plan | None = None,
) -> pd.DataFrame:
    """Aggregate a sweep: its setup runs' metrics, setups.csv and the figures.

    A grid's setup runs exist from when its jobs were planned, and are filled in here; a setup without one (an
    Optuna study's, or a sweep tracked before setups were planned) gets one here, a child of the sweep run.
    ``jobs`` is the sweep's job table from memory; without it, it is read from the sweep's job runs in MLflow.
    ``plan``: the sweep added seeds in batches (``seeds=auto``): the report says when each verdict was decided.
    """
    start = time.perf_counter()
    client, experiment_id = tracker.client, tracker.experiment_id
    if jobs is None:
        jobs = job_table(client, experiment_id, sweep.sweep_id)
    existing = {setup: run.run_id for setup, run in sweep.setup_runs(client).items()}
    params0 = jobs["params"].iloc[0]
    r_min, r_max = float(params0["env.r_min"]), float(params0["env.r_max"])
    table = analyze(jobs, r_min, r_max)
    metric_columns = [c for c in table.columns if c not in ("setup", "seeds", *params0)]
    rows = {row["setup"]: row for _, row in table.iterrows()}
    new = [setup for setup in rows if setup not in existing]
    tags = {setup: sweep.setup_tags(setup) for setup in new}
    named = [
        *(k for k in NAMED_ALWAYS if k in params0),
        *(k for k in params0 if k not in NAMED_ALWAYS and table[k].nunique() > 1),
    ]
    opened = tracker.open(
        [NewRun(run_name({k: rows[s][k] for k in named}), tags[s], {k: str(rows[s][k]) for k in params0}) for s in new]
    )
    run_ids = dict(zip(new, opened, strict=True))
    for setup in rows:
        if setup in existing:  # a rerun of the report updates the setup's run (its params cannot change)
            tracker.reopen(existing[setup])
            run_ids[setup] = existing[setup]
    tracker.finish(
        {
            run_ids[setup]: Record(metrics=summary_metrics({k: row[k] for k in metric_columns if pd.notna(row[k])}))
            for setup, row in rows.items()
        }
    )
    folder = Path(out_dir or ".") / "report"
    found, decisions = write_outputs(table, jobs, folder, r_min, r_max, plan=plan)
    tracker.log_metrics(sweep.run_id, sweep_metrics(found, decisions))
    tracker.log_artifacts(sweep.run_id, str(folder), "report")
    log.info(
        "report of sweep %s: %d setups, %d jobs in %.1fs -> %s; in MLflow's UI: %s",
        sweep.sweep_id,
        len(table),
        len(jobs),
        time.perf_counter() - start,
        folder,
        ui_link(tracker.uri, tracker.experiment_id),
    )
    return table


def draw_figures(table: pd.DataFrame, jobs: pd.DataFrame, folder: Path) -> None:
    """Figures 5 and 7 (vs minibatch at capacity 500), 6 and 8 (vs capacity at minibatch 10 and 50), 9, 1-2."""
    if all(key in table for key in NAMED_ALWAYS):
        table = table.assign(capacity=table[NAMED_ALWAYS[0]].astype(int), batch=table[NAMED_ALWAYS[1]].astype(int))
        for name, mean_column in [
            ("convergence_stability", "convergence_stability_mean"),
            ("experiment_stability",) * 2,
        ]:
            if mean_column not in table:
                continue
            at_500 = table[table["capacity"] == 500]
            if at_500["batch"].nunique() >= 2:
                stability_lines(at_500, "batch", mean_column, f"{name}_vs_minibatch.png", folder, "minibatch size")
            for batch in (10, 50):
                lines = table[table["batch"] == batch]
                if lines["capacity"].nunique() >= 2:
                    filename = f"{name}_vs_capacity_b{batch}.png"
                    stability_lines(lines, "capacity", mean_column, filename, folder, "replay buffer size")
        preferred = table[(table["capacity"] == 500) & (table["batch"] == 10)]
    else:
        table, preferred = table.assign(batch="all"), table.iloc[:0]
    learnings_vs_instability(table, folder / "learnings_vs_instability.png")
    setup = (preferred if len(preferred) else table).iloc[0]["setup"]
    seeds = jobs[jobs["setup"] == setup].sort_values("seed")
    learning_curves(np.stack(seeds["returns"].to_list()), seeds["seed"].to_list(), folder / "learning_curves.png")


def format_ci(row: pd.Series, name: str, mean_column: str) -> str:
    """ "mean [low, high]", or the mean alone where the setup has no CI."""
    low, high = row.get(f"{name}_ci_low"), row.get(f"{name}_ci_high")
    if low is None or pd.isna(low):
        return f"{row[mean_column]:.4f}"
    return f"{row[mean_column]:.4f} [{low:.4f}, {high:.4f}]"


def verdict(
    table: pd.DataFrame, jobs: pd.DataFrame, r_min: float, r_max: float, found: dict[str, Reliability]
) -> list[str]:
    """The paper's two claims on this sweep, markdown lines: each part's estimate, CI and p, and each claim's
    verdict (decided in ``src.analysis.verdicts``, the seed as the unit) with its replication probability
    (``found``, by verdict key); beside claim 1, the paper's own rule (eta^2 over the runs)."""
    if not all(key in table for key in NAMED_ALWAYS) or table[NAMED_ALWAYS[1]].nunique() < 2:
        return [
            "The sweep does not vary minibatch size, so the paper's claims cannot be tested on it; the comparisons "
            "of every factor below test what it varies."
        ]
    level = f"{1 - PRIMARY_ALPHA:.1%}"
    lines = [
        f"The paper's two claims are the primary verdicts. They share α = {ALPHA:g} (Bonferroni: {PRIMARY_ALPHA:g} "
        "each), and each holds only where every one of its parts does (an intersection-union test, Berger 1982, "
        f"each part at {PRIMARY_ALPHA:g} with its {level} CI). Every test and CI takes the seed as its unit: a "
        "seed's runs share its initial weights, exploration, sampling and start states across setups, so they "
        "are not independent.",
        "",
        "### Claim 1: minibatch size matters more than replay buffer size",
        "",
    ]
    eta = _paper_eta(table, jobs, r_min, r_max)
    parts = [(name, found.get(f"claim 1, {name}: minibatch explains more variance than capacity")) for name in eta]
    if any(r for _, r in parts):
        lines += [
            f"| metric | η² minibatch | η² capacity | ω² minibatch − ω² capacity [{level} CI] | p | "
            "outcome (replication) |",
            "|---|---|---|---|---|---|",
        ]
        for name, r in parts:
            if r is not None:
                v = r.verdict
                lines.append(
                    f"| {name} | {eta[name][0]:.3f} | {eta[name][1]:.3f} | "
                    f"{_interval_cell(v.estimate[0], v.low[0], v.high[0])} | {v.p[0]:.2g} | {outcome_cell(r)} |"
                )
        lines += [
            "",
            f"ω² (Hays) is η² less what the number of levels explains by chance ({table[NAMED_ALWAYS[1]].nunique()} "
            f"minibatch sizes, {table[NAMED_ALWAYS[0]].nunique()} capacities), so it is below 0 where a factor "
            "explains less than chance; its CI is the delete-one-seed jackknife's. The paper's own rule, η² "
            "minibatch > η² capacity, holds for "
            + (", ".join(name for name, (b, c) in eta.items() if b > c) or "neither metric")
            + ".",
        ]
    lines += [
        "",
        verdict_line(found.get(CLAIM_1), f"the ω² difference's {level} CI above 0, for both metrics"),
        "",
        "### Claim 2: minibatch 10 is the most stable",
        "",
    ]
    comparisons = [r for key, r in found.items() if key.startswith("claim 2: s_")]
    if not comparisons:
        return [*lines, "The sweep has no minibatch 10 to compare with others."]
    lines += [
        f"| comparison | 10 − other [{level} CI] | p | outcome (replication) | seeds for 0.8 |",
        "|---|---|---|---|---|",
    ]
    for r in comparisons:
        v = r.verdict
        lines.append(
            f"| {v.key.removeprefix('claim 2: ')} | {_interval_cell(v.estimate[0], v.low[0], v.high[0])} | "
            f"{v.p[0]:.2g} | {outcome_cell(r)} | {r.needed[TARGETS[0]] or '–'} |"
        )
    lines += [
        "",
        "Each comparison is a paired t-test over the seeds of each seed's mean difference over the capacities both "
        "minibatch sizes have; s_exp as each run's share of eqs. 7-9 (its mean with the setup's other seeds), "
        "with the jackknife's standard error.",
        "",
        verdict_line(found.get(CLAIM_2), f"minibatch 10 more stable than every other size, p < {PRIMARY_ALPHA:g} each"),
    ]
    return lines


def _paper_eta(table: pd.DataFrame, jobs: pd.DataFrame, r_min: float, r_max: float) -> dict[str, tuple[float, float]]:
    """The paper's rule's numbers: eta^2 of minibatch and of capacity (one-way, over the runs for s_conv and over
    the setups for s_exp), by part of claim 1."""
    params = pd.DataFrame(list(jobs["params"]))
    s_conv = [metrics.convergence_stability(c, r_min, r_max) for c in jobs["returns"]]
    found = {}
    if params[NAMED_ALWAYS[0]].nunique() >= 2:
        found["s_conv per run"] = tuple(
            stats.variance_explained(s_conv, params[key].astype(float))[0] for key in (NAMED_ALWAYS[1], NAMED_ALWAYS[0])
        )
        if "experiment_stability" in table:
            found["s_exp per setup"] = tuple(
                stats.variance_explained(table["experiment_stability"], table[key].astype(float))[0]
                for key in (NAMED_ALWAYS[1], NAMED_ALWAYS[0])
            )
    return found


def seeds_text(r: Reliability) -> str:
    """ "0.8 from 10 seeds, 0.95 from 30" (None: not within the curve)."""
    parts = [
        f"{t:g} from {r.needed[t]} seeds" if r.needed[t] else f"{t:g} not within {int(r.curve.index.max())}"
        for t in TARGETS
    ]
    return ", ".join(parts)


def outcome_cell(r: Reliability | None) -> str:
    """ "supported (83 %)": the outcome and its replication probability (none for a descriptive rank); n/a where
    the verdict cannot be made."""
    if r is None:
        return "n/a"
    return r.outcome if np.isnan(r.replication) else f"{r.outcome} ({r.replication:.0%})"


def verdict_line(r: Reliability | None, rule: str) -> str:
    """The verdict in bold, its rule, how often it replicates and the seeds it needs."""
    if r is None:
        return "**Verdict:** cannot be tested on this sweep (it lacks the setups the claim compares)."
    return (
        f"**Verdict:** {r.outcome} on this sweep ({rule}). An independent sweep of as many seeds is predicted to "
        f"give the same verdict with probability {r.replication:.0%}; to replicate with probability {seeds_text(r)}."
    )


def level_estimates(found: list[Reliability], factor: str, table: pd.DataFrame) -> pd.DataFrame:
    """One row per level of ``factor`` and stability metric: its mean and 95 % CI on the sweep, its rank, and
    its test against the most stable level (the level ranked 1), from the verdicts ``found``."""
    by_key = {r.verdict.key: r for r in found}
    rows = []
    for label in STABILITY.values():
        levels = ordered_levels(table[factor])
        ranks = {level: by_key.get(rank_key(factor, level, label)) for level in levels}
        best = next((level for level, r in ranks.items() if r is not None and r.outcome == "rank 1"), None)
        for level, r in ranks.items():
            if r is None:
                continue
            test = by_key.get(comparison_key(factor, level, best, label))
            v = r.verdict
            rows.append(
                {
                    "metric": label,
                    "level": level,
                    "mean": v.estimate[0],
                    "low": v.low[0],
                    "high": v.high[0],
                    "rank": r,
                    "test": test,
                    "best": level == best,
                }
            )
    return pd.DataFrame(rows)


def _interval_cell(estimate: float, low: float, high: float) -> str:
    return f"{estimate:.4f} [{low:.4f}, {high:.4f}]" if np.isfinite(low) else f"{estimate:.4f}"


def factor_section(found: list[Reliability], table: pd.DataFrame) -> list[str]:
    """Comparisons of every factor the sweep varies, markdown lines: eta^2 per factor and metric, which factor
    explains most, and each factor's levels ranked with their tests against the most stable level."""
    factors = [f for f in table.columns if any(r.verdict.key.startswith(f"{FACTOR_PREFIX}{f}=") for r in found)]
    if not factors:
        return []
    by_key = {r.verdict.key: r for r in found}
    lines = [
        "## Comparisons of every factor",
        "",
        "Exploratory: these verdicts are not the paper's claims, and they are many, so they are held to a false "
        f"discovery rate of {ALPHA:g} together (Benjamini-Yekutieli, valid however the tests depend on each other, "
        "as they share the seeds), over every pair of every factor's levels on every metric and every factor's "
        "ANOVA. For each param that the runs vary and each stability metric (per run; s_exp per run is its share "
        "of eqs. 7-9, its mean with the other seeds of its setup): the factor's eta² over the runs, tested by the "
        "repeated-measures ANOVA of the seeds' means per level (Greenhouse-Geisser); then its levels ranked by "
        "their mean (descriptive: the rank and its marginal 95 % t CI over the seeds' means are not verdicts), "
        "each compared with the most stable level: a paired t-test over the seeds of each seed's mean difference "
        "over the setups that differ only in this param. Its CI is at the false-coverage level that matches the "
        "decisions (Benjamini and Yekutieli 2005), so it excludes 0 exactly where the row is decided. s_exp's "
        "tests take the jackknife's standard error. Replication and seeds as in the section below. Figures: "
        f"`factor_<param>.png`. A param with more than {MAX_LEVELS} levels (a continuous one, such as an Optuna "
        "study's) is not compared level by level.",
        "",
        "| factor | metric | eta² | ANOVA p (BY) | outcome (replication) | seeds for 0.8 |",
        "|---|---|---|---|---|---|",
    ]
    for factor in factors:
        for label in STABILITY.values():
            r = by_key.get(eta_key(factor, label))
            if r is not None:
                lines.append(
                    f"| {factor} | {label} | {r.verdict.estimate[0]:.3f} | {r.verdict.p[0]:.2g} | "
                    f"{outcome_cell(r)} | {r.needed[TARGETS[0]] or '–'} |"
                )
    diverging = [(factor, by_key.get(divergence_key(factor))) for factor in factors]
    if any(r for _, r in diverging):
        lines += [
            "",
            "Divergence by factor (the highest level's rate less the lowest's; the test of each seed's share of "
            "diverged runs per level, with the seed as the unit): "
            + "; ".join(
                f"{factor}: {r.verdict.estimate[0]:.2f}, BY p {r.verdict.p[0]:.2g}, {outcome_cell(r)}"
                for factor, r in diverging
                if r is not None
            )
            + ".",
        ]
    most = [(label, by_key.get(most_key(label))) for label in STABILITY.values()]
    if any(r for _, r in most):
        lines += [
            "",
            "Which factor explains most variance: "
            + "; ".join(f"{label}: {outcome_cell(r)}" for label, r in most if r is not None)
            + ".",
        ]
    for factor in factors:
        levels = level_estimates(found, factor, table)
        lines += ["", f"### {factor}", "", f"![levels of {factor}](factor_{slug(factor)}.png)", ""]
        lines += [
            "| metric | level | mean [95 % CI] | rank | − most stable [CI] | BY p | test | "
            "outcome (replication) | seeds for 0.8 |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for _, row in levels.iterrows():
            test = row["test"]
            cells = [row["metric"], row["level"], _interval_cell(row["mean"], row["low"], row["high"])]
            cells.append(outcome_cell(row["rank"]))
            if test is None:
                cells += ["most stable", "", "", "", ""]
            else:
                v = test.verdict
                cells += [
                    _interval_cell(v.estimate[0], v.low[0], v.high[0]),
                    f"{v.p[0]:.2g}",
                    v.rule.split(" t-test")[0],
                    outcome_cell(test),
                    str(test.needed[TARGETS[0]] or "–"),
                ]
            lines.append("| " + " | ".join(cells) + " |")
    return [*lines, ""]


def reliability_section(found: list[Reliability]) -> list[str]:
    """Every verdict but the factor comparisons (their own section) with its estimate, p, replication probability
    and the seeds it needs; markdown lines."""
    found = [r for r in found if not r.verdict.key.startswith(FACTOR_PREFIX)]
    if not found:
        return []
    lines = [
        "## How sure: every verdict, how often it replicates, and the seeds it needs",
        "",
        "Replication: the predicted probability that an independent sweep with as many seeds gives the same "
        "verdict. Each replicate is drawn in two stages (a Bayesian bootstrap of the seeds, then as many seeds "
        "from it; one draw serves every setup, since a seed pairs its runs), so it carries both this sweep's "
        "uncertainty about the effect and the new sweep's own noise. Seeds needed: the number of seeds from which "
        "on a sweep like this one is predicted to give the same verdict with probability 0.8 and 0.95 (the same "
        "draws at n seeds; see `src.analysis.replication`). The curves are in `power.png`.",
        "",
        "| verdict | outcome | estimate [CI] | p | replication | seeds for 0.8 | seeds for 0.95 |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in found:
        v = r.verdict
        ci = f" [{v.low[0]:.4f}, {v.high[0]:.4f}]" if np.isfinite(v.low[0]) else ""
        needed = [str(r.needed[t]) if r.needed[t] else f"> {int(r.curve.index.max())}" for t in TARGETS]
        lines.append(
            f"| {v.key} | {r.outcome} | {v.estimate[0]:.4f}{ci} | {v.p[0]:.2g} | {r.replication:.0%} | "
            + " | ".join(needed)
            + " |"
        )
    return [*lines, ""]


def markdown_report(
    table: pd.DataFrame,
    jobs: pd.DataFrame,
    params: list[str],
    r_min: float,
    r_max: float,
    found: list[Reliability],
) -> str:
    keys = [p for p in params if p in table and (p in NAMED_ALWAYS or table[p].nunique() > 1)]
    lines = [
        "# Stability report",
        "",
        f"{len(jobs)} runs in {len(table)} setups. 95 % CIs over seeds: Student's t for the means of per-run "
        "metrics, the jackknife over seeds for the across-runs statistics (s_exp, RR).",
        "",
    ]
    header = [
        *keys,
        "n",
        "s_conv [CI]",
        "s_exp [CI]",
        "learnings [CI]",
        "final return [CI]",
        "DT",
        "SRT",
        "max DD",
        "RR",
    ]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for _, row in table.iterrows():
        cells = [str(row[k]) for k in keys] + [f"{row['n_seeds']:.0f}"]
        cells += [format_ci(row, "convergence_stability", "convergence_stability_mean")]
        cells += [
            format_ci(row, "experiment_stability", "experiment_stability")
            if "experiment_stability" in row and pd.notna(row.get("experiment_stability"))
            else "n/a"
        ]
        cells += [format_ci(row, "learnings", "learnings_mean"), format_ci(row, "final_return", "final_return_mean")]
        cells += [
            f"{row.get(c, float('nan')):.3g}"
            for c in ("dispersion_across_time_mean", "short_term_risk_mean", "max_drawdown_mean", "risk_across_runs")
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "DT: dispersion across time (IQR of differences, lower is steadier); SRT: short-term risk (CVaR of "
        "differences, higher is safer); max DD: maximum drawdown; RR: risk across runs (CVaR of final returns).",
        "",
        "## The paper's claims",
        "",
        *verdict(table, jobs, r_min, r_max, {r.verdict.key: r for r in found}),
        "",
        *factor_section(found, table),
        *reliability_section(found),
    ]
    return "\n".join(lines)


def find_sweep(tracker: Tracker, sweep_id: str | None) -> Sweep:
    """The sweep ``sweep_id`` of the tracker's experiment, or its latest sweep."""
    found = retry(
        tracker.client.search_runs,
        [tracker.experiment_id],
        runs_filter(RunKind.SWEEP, sweep_id),
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    if not found:
        raise SystemExit(f"no sweep {sweep_id or ''} in experiment {tracker.experiment_id}")
    run = found[0]
    return Sweep(tracker.uri, tracker.experiment_id, run.data.tags[Tag.SWEEP_ID], run.info.run_id)
