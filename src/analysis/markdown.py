"""The report's text: markdown tables and lines of a sweep's setups, claims, factor comparisons and verdicts."""

from __future__ import annotations

import numpy as np
import pandas as pd

from src.analysis.replication import TARGETS, Reliability
from src.analysis.tables import level_estimates, paper_eta
from src.analysis.verdicts import (
    ALPHA,
    CLAIM_1,
    CLAIM_2,
    EQUIVALENT,
    FACTOR_PREFIX,
    MAX_LEVELS,
    NO_EVIDENCE,
    PRIMARY_ALPHA,
    STABILITY,
    divergence_key,
    eta_key,
    most_key,
)
from src.tracking.run_schema import NAMED_ALWAYS, slug

OUTCOMES = (
    "Outcomes: a comparison is decided one way or the other where its test rejects; it is *equivalent* where it "
    "does not and its CI lies within ± its metric's margin, the smallest difference worth finding, shown with the "
    "outcome (two one-sided tests at the CI's level); otherwise there is *no evidence* at the sweep's seeds. No "
    "evidence is not a verdict that no difference exists: too few seeds fail to find one whatever the truth, so it "
    "has no replication probability, and its seeds are those from which its t-test finds a true difference of the "
    "margin with probability 0.8 and 0.95 (the noncentral t at the spread of the seeds' differences on this sweep)."
)


def format_ci(row: pd.Series, name: str, mean_column: str) -> str:
    """ "mean [low, high]", or the mean alone where the setup has no CI."""
    low, high = row.get(f"{name}_ci_low"), row.get(f"{name}_ci_high")
    if low is None or pd.isna(low):
        return f"{row[mean_column]:.4f}"
    return f"{row[mean_column]:.4f} [{low:.4f}, {high:.4f}]"


def interval_cell(estimate: float, low: float, high: float) -> str:
    return f"{estimate:.4f} [{low:.4f}, {high:.4f}]" if np.isfinite(low) else f"{estimate:.4f}"


def seeds_text(r: Reliability) -> str:
    """ "0.8 from 10 seeds, 0.95 from 30" (None: not within the curve); for no evidence, the seeds to find a
    difference of the margin: "0.8 from 41 seeds, 0.95 from 54" (None: no margin, or beyond 10,000 seeds)."""
    if r.no_evidence:
        return ", ".join(f"{t:g} from {r.needed[t]} seeds" if r.needed[t] else f"{t:g}: –" for t in TARGETS)
    parts = [
        f"{t:g} from {r.needed[t]} seeds" if r.needed[t] else f"{t:g} not within {int(r.curve.index.max())}"
        for t in TARGETS
    ]
    return ", ".join(parts)


def outcome_text(r: Reliability) -> str:
    """The outcome in words: "no evidence at 6 seeds" for a test that did not reject, "equivalent within ±0.01"."""
    if r.no_evidence:
        return f"{NO_EVIDENCE} at {r.seeds} seeds"
    return f"{EQUIVALENT} within ±{r.verdict.margin:g}" if r.outcome == EQUIVALENT else r.outcome


def outcome_cell(r: Reliability | None) -> str:
    """ "supported (83 %)": the outcome and its replication probability (none for a descriptive rank, or no
    evidence); n/a where the verdict cannot be made."""
    if r is None:
        return "n/a"
    return outcome_text(r) if np.isnan(r.replication) else f"{outcome_text(r)} ({r.replication:.0%})"


def replication_cell(r: Reliability) -> str:
    """ "83 %", or – where the verdict has no replication probability (descriptive, or no evidence)."""
    return "–" if np.isnan(r.replication) else f"{r.replication:.0%}"


def seeds_cell(r: Reliability, target: float = TARGETS[0]) -> str:
    """The seeds for replication ``target``, or for a test without evidence the seeds to find its margin with power
    ``target`` (marked "to find ±margin"); – where none."""
    n = r.needed[target]
    if n is None:
        return "–"
    return f"{n} to find ±{r.verdict.margin:g}" if r.no_evidence else str(n)


def verdict_line(r: Reliability | None, rule: str) -> str:
    """The verdict in bold, its rule, how often it replicates and the seeds it needs."""
    if r is None:
        return "**Verdict:** cannot be tested on this sweep (it lacks the setups the claim compares)."
    if r.no_evidence:
        return (
            f"**Verdict:** {NO_EVIDENCE} at {r.seeds} seeds ({rule}): no part is decided against the claim, and not "
            "every part for it. This is not a verdict, and has no replication probability: too few seeds fail to "
            "decide whatever the truth. The comparisons above say how many seeds would find their margins."
        )
    return (
        f"**Verdict:** {r.outcome} on this sweep ({rule}). An independent sweep of as many seeds is predicted to "
        f"give the same verdict with probability {r.replication:.0%}; to replicate with probability {seeds_text(r)}."
    )


def claims_section(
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
    eta = paper_eta(table, jobs, r_min, r_max)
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
                    f"{interval_cell(v.estimate[0], v.low[0], v.high[0])} | {v.p[0]:.2g} | {outcome_cell(r)} |"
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
            f"| {v.key.removeprefix('claim 2: ')} | {interval_cell(v.estimate[0], v.low[0], v.high[0])} | "
            f"{v.p[0]:.2g} | {outcome_cell(r)} | {seeds_cell(r)} |"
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
                    f"{outcome_cell(r)} | {seeds_cell(r)} |"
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
            cells = [row["metric"], row["level"], interval_cell(row["mean"], row["low"], row["high"])]
            cells.append(outcome_cell(row["rank"]))
            if test is None:
                cells += ["most stable", "", "", "", ""]
            else:
                v = test.verdict
                cells += [
                    interval_cell(v.estimate[0], v.low[0], v.high[0]),
                    f"{v.p[0]:.2g}",
                    v.rule.split(" t-test")[0],
                    outcome_cell(test),
                    seeds_cell(test),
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
        beyond = f"> {int(r.curve.index.max())}" if len(r.curve) else "–"  # not within the curve
        needed = [seeds_cell(r, t) if r.no_evidence or r.needed[t] else beyond for t in TARGETS]
        lines.append(
            f"| {v.key} | {outcome_text(r)} | {v.estimate[0]:.4f}{ci} | {v.p[0]:.2g} | "
            f"{replication_cell(r)} | " + " | ".join(needed) + " |"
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
        OUTCOMES,
        "",
        "## The paper's claims",
        "",
        *claims_section(table, jobs, r_min, r_max, {r.verdict.key: r for r in found}),
        "",
        *factor_section(found, table),
        *reliability_section(found),
    ]
    return "\n".join(lines)


def divergence_note(diverged: int, changed: list[str]) -> str:
    """What the report does with the ``diverged`` runs, and the verdicts that change where they are left out
    instead (``tables.diverged_left_out``)."""
    return (
        f"{diverged} runs diverged (a non-finite loss or Q-value). The setup table and the figures describe the "
        "other runs; every verdict counts a diverged run at each metric's worst value (stability and gain 0, "
        "return r_min, its pairs of eqs. 7-9 at 0), so that diverging never looks stable. Each setup's rate, with "
        "its exact 95 % CI, is in setups.csv (`divergence_rate`), and each factor's test of it below. Sensitivity, "
        "with the diverged runs left out instead: " + ("; ".join(changed) + "." if changed else "no verdict changes.")
    )
