"""A sweep's tables, computed from its job table (``src.analysis.jobs``): each setup's metrics with their CIs
(eqs. 4-9, Appendix A, Chan et al.), each run's, each factor level's estimates, and the verdicts with their
replication. Pure: the files are ``src.analysis.report_files``'s, the text ``src.analysis.markdown``'s."""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd
from scipy import stats as scipy_stats

from src.analysis import metrics, stats
from src.analysis.panel import PER_RUN, Panel
from src.analysis.parallel import parallel_map
from src.analysis.replication import Reliability, reliability
from src.analysis.sequential import Decision
from src.analysis.verdicts import (
    MARGINS,
    STABILITY,
    comparison_key,
    ordered_levels,
    rank_key,
    report_verdicts,
)
from src.tracking.run_schema import NAMED_ALWAYS, slug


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
    if len(curves) >= 2:  # statistics of all runs together, with jackknife CIs over seeds
        pairs = metrics.pairwise_experiment_stability(curves, r_min, r_max)
        out["experiment_stability_std"], out["experiment_stability"] = float(pairs.std()), float(pairs.mean())
        out["dispersion_across_runs"] = float(metrics.dispersion_across_runs(curves, r_min, r_max).mean())
        out["risk_across_runs"] = metrics.risk_across_runs(curves, r_min, r_max, last=min(5, n))
    if len(curves) >= 3:
        leave_one_out = {
            "experiment_stability": metrics.experiment_stability_leave_one_out(curves, r_min, r_max),
            "dispersion_across_runs": metrics.dispersion_across_runs_leave_one_out(curves, r_min, r_max),
            "risk_across_runs": [
                metrics.risk_across_runs(np.delete(curves, k, axis=0), r_min, r_max, last=min(5, n))
                for k in range(len(curves))
            ],
        }
        for name, values in leave_one_out.items():
            _, out[f"{name}_ci_low"], out[f"{name}_ci_high"] = stats.jackknife_interval(out[name], values)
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


def assess(
    jobs: pd.DataFrame, r_min: float, r_max: float, seed: int = 0, margins: Mapping[str, float] = MARGINS
) -> list[Reliability]:
    """Every verdict of the report on the job table, with its replication probability and seeds needed; ``margins``:
    each metric's equivalence margin."""
    verdicts = functools.partial(report_verdicts, margins=dict(margins))
    return reliability(Panel.from_jobs(jobs, r_min, r_max), verdicts, seed=seed)


SKIPPED_COLUMNS = ("run", "setup", "seed", "points", "last_step", "reason")  # a left-out run's row, then its settings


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
        left_out = skipped[[c for c in skipped.columns if c in {*SKIPPED_COLUMNS, *params}]]
        runs = pd.concat([runs, left_out.rename(columns={"run": "run_id", "reason": "skipped"})], ignore_index=True)
    return runs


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


def paper_eta(table: pd.DataFrame, jobs: pd.DataFrame, r_min: float, r_max: float) -> dict[str, tuple[float, float]]:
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


def diverged_left_out(
    jobs: pd.DataFrame, found: list[Reliability], r_min: float, r_max: float, margins: Mapping[str, float] = MARGINS
) -> list[str]:
    """The sensitivity of the verdicts to the diverged runs: "key: outcome -> outcome" for each verdict that
    changes where the diverged runs are left out instead of counted at the worst value."""
    panel = Panel.from_jobs(jobs, r_min, r_max, diverged="drop") if not jobs["diverged"].all() else None
    dropped = report_verdicts(panel, panel.observed(), dict(margins)) if panel else []
    outcome = {v.key: str(v.outcome[0]) for v in dropped if not v.descriptive}
    return [f"{r.verdict.key}: {r.outcome} -> {outcome[r.verdict.key]}" for r in found
            if r.verdict.key in outcome and outcome[r.verdict.key] != r.outcome]  # fmt: skip


def sweep_metrics(found: list[Reliability], decisions: Sequence[Decision] = ()) -> dict[str, float]:
    """The sweep run's metrics: each verdict's replication probability and the seeds it needs (MLflow keys), or for
    a test without evidence the seeds to find its margin (``seeds_to_find_margin_<power>/``); with ``seeds=auto``,
    the seeds at which each verdict was decided (``decided_at_seeds/``), or 1 under ``open/``, and its inference
    after stopping (``stagewise_p/``, ``median_unbiased/``)."""
    values = {}
    for r in found:
        key = slug(r.verdict.key)
        if not np.isnan(r.replication):
            values[f"replication/{key}"] = r.replication
        for target, n in r.needed.items():
            if n is not None:
                kind = "seeds_to_find_margin" if r.no_evidence else "seeds_needed"
                values[f"{kind}_{target:g}/{key}"] = float(n)
    for d in decisions:
        values[f"decided_at_seeds/{slug(d.key)}" if d.decided else f"open/{slug(d.key)}"] = float(d.seeds or 1)
        after = {"stagewise_p": d.p, "median_unbiased": d.median_unbiased}
        values.update({f"{name}/{slug(d.key)}": float(v) for name, v in after.items() if np.isfinite(v)})
    return values
