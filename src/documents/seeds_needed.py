"""Regenerate docs/seeds.md: how many seeds the paper's verdicts need, predicted from 10 seeds and observed on 100.

    python -m src.seeds [seeds=100] [set_size=10] [out=DIR] [mlflow.tracking_uri=URI]

Runs the paper's grid with 100 seeds at 50 and 300 episodes, and DQN at 300 episodes (each a
``python -m src.train`` command; a sweep already in the store is resumed, i.e. skipped), then reads them back
and writes the document: every verdict on all 100 seeds, on 10 disjoint sets of 10 seeds, and as predicted
from the first 10 seeds alone.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from src.analysis.markdown import replication_cell, seeds_text
from src.analysis.panel import Panel
from src.analysis.replication import SEEDS_GRID, TARGETS, Reliability, outcomes, reliability
from src.analysis.sequential import Plan, decide_jobs, sequential_section
from src.analysis.verdicts import (
    CLAIM_1,
    CLAIM_2,
    PRIMARY_ALPHA,
    STABILITY,
    claim_2,
    compared_factors,
    factor_comparisons,
    level_comparison,
    ordered_levels,
    paper_claims,
    rank_key,
)
from src.config.check import ConfigError
from src.documents.common import (
    SWEEPS,
    command_line,
    completed_trials,
    dqn_reliability,
    dqn_verdicts,
    provenance,
    run_train,
    sweep_tables,
    write_document,
)
from src.tracking.connection import open_experiment, search_all
from src.tracking.provenance import PROJECT_ROOT
from src.tracking.run_schema import RunKind, runs_filter

HEADLINES = (CLAIM_1, CLAIM_2)
SUBSETS = 400  # random sets of the seeds that give each verdict's true replication probability (calibration)
CALIBRATED = 0.1  # a verdict's predictions are calibrated where their mean is within this of the truth
AUTO = ["seeds=auto"]  # the grid at 50 episodes with seeds added until decided (conf/seeds/auto.yaml)


def seed_sets(jobs: pd.DataFrame, size: int) -> list[pd.DataFrame]:
    """The job table split into disjoint sets of ``size`` consecutive seeds."""
    seeds = np.sort(jobs["seed"].unique())
    return [jobs[jobs["seed"].isin(seeds[k : k + size])] for k in range(0, len(seeds) - size + 1, size)]


def outcomes_on(jobs: pd.DataFrame, r_min: float, r_max: float) -> dict[str, str]:
    """Every paper verdict's outcome on one job table."""
    panel = Panel.from_jobs(jobs, r_min, r_max)
    return {v.key: str(v.outcome[0]) for v in paper_claims(panel, panel.observed())}


def estimate_cell(r: Reliability) -> str:
    v = r.verdict
    ci = f" [{v.low[0]:+.4f}, {v.high[0]:+.4f}]" if np.isfinite(v.low[0]) else ""
    return f"{v.estimate[0]:+.4f}{ci}, p = {v.p[0]:.2g}"


def grid_section(name: str, jobs: pd.DataFrame, size: int) -> tuple[list[str], dict[str, dict]]:
    """One grid's tables: the verdicts on all seeds, on disjoint sets of ``size`` seeds, and predicted from the
    first ``size`` seeds alone."""
    seeds = jobs["seed"].nunique()
    sizes = [n for n in (size, 2 * size, 5 * size) if 2 * n <= seeds]  # at least two disjoint sets of each
    full = {r.verdict.key: r for r in reliability(Panel.from_jobs(jobs, 0.0, 200.0), paper_claims)}
    sets = {n: [outcomes_on(s, 0.0, 200.0) for s in seed_sets(jobs, n)] for n in sizes}
    grid = sorted({*SEEDS_GRID, *sizes})
    first_panel = Panel.from_jobs(seed_sets(jobs, size)[0], 0.0, 200.0)
    first = {r.verdict.key: r for r in reliability(first_panel, paper_claims, seeds_grid=grid)}
    lines = [
        f"### {name} episodes: every verdict on {seeds} seeds, and on {len(sets[size])} disjoint sets of {size}",
        "",
        f"| verdict | on {seeds} seeds: outcome | effect [95 % CI], p | replication ({seeds} seeds) | "
        f"sets of {size} agreeing with it |",
        "|---|---|---|---|---|",
    ]
    summary = {}
    for key, r in full.items():
        agree = sum(s.get(key) == r.outcome for s in sets[size])
        lines.append(
            f"| {key} | {r.outcome} | {estimate_cell(r)} | {replication_cell(r)} | {agree} of {len(sets[size])} |"
        )
        summary[key] = {"outcome": r.outcome, "agree": agree, "sets": len(sets[size])}
    lines += [
        "",
        f"Predicted from the first {size} seeds alone, against what the disjoint sets of the {seeds} seeds gave. "
        f"*Observed at n*: the share of the disjoint sets of n seeds ("
        + ", ".join(f"{len(sets[n])} of {n}" for n in sizes)
        + f") whose verdict is the one the first {size} seeds gave.",
        "",
        f"| verdict | first {size} seeds: outcome | predicted P(same) at {' / '.join(map(str, sizes))} | observed at "
        f"{' / '.join(map(str, sizes))} | predicted seeds for 0.8, 0.95 |",
        "|---|---|---|---|---|",
    ]
    for key, r in first.items():
        predicted = " / ".join("–" if n not in r.curve else f"{r.curve[n]:.2f}" for n in sizes)
        observed = " / ".join(f"{np.mean([s.get(key) == r.outcome for s in sets[n]]):.2f}" for n in sizes)
        lines.append(f"| {key} | {r.outcome} | {predicted} | {observed} | {seeds_text(r)} |")
        summary.setdefault(key, {"outcome": "n/a", "agree": 0, "sets": len(sets[size])})
        summary[key] |= {"first": r.outcome, "needed": {t: r.needed[t] for t in TARGETS}}
    return [*lines, ""], summary


def subset_counts(m: int, size: int, subsets: int, rng: np.random.Generator) -> np.ndarray:
    """(subsets, m) draws of ``size`` of the m seeds without replacement, as counts of ones and zeros."""
    counts = np.zeros((subsets, m))
    for row in counts:
        row[rng.choice(m, size, replace=False)] = 1.0
    return counts


def calibration_section(name: str, jobs: pd.DataFrame, size: int, subsets: int = SUBSETS) -> list[str]:
    """Whether the predicted replication from ``size`` seeds is calibrated. Each disjoint set of ``size`` seeds
    that decides a verdict predicts P(the same verdict from ``size`` new seeds); the truth is that verdict's share
    among ``subsets`` random sets of ``size`` of all the seeds (all the seeds standing in for the population).
    A verdict's predictions are calibrated where their mean over the sets is within ±``CALIBRATED`` of the truth."""
    full = Panel.from_jobs(jobs, 0.0, 200.0)
    (truth,) = outcomes(full, paper_claims, [subset_counts(full.n_seeds, size, subsets, np.random.default_rng(0))])
    sets = seed_sets(jobs, size)
    found: dict[str, list[tuple[float, float]]] = {}
    for k, jobs_of_set in enumerate(sets):
        for r in reliability(Panel.from_jobs(jobs_of_set, 0.0, 200.0), paper_claims, seeds_grid=(size,), seed=k):
            if not (r.verdict.descriptive or r.no_evidence):
                found.setdefault(r.verdict.key, []).append(
                    (r.replication, float(np.mean(truth[r.verdict.key] == r.outcome)))
                )
    lines = [
        f"### {name} episodes: are the predictions from {size} seeds calibrated?",
        "",
        f"Each of the {len(sets)} disjoint sets of {size} seeds that decides a verdict (rejects, or finds it "
        f"equivalent) predicts the probability that {size} new seeds give the same verdict. The truth: that "
        f"verdict's share among {subsets} random sets of {size} of the {full.n_seeds} seeds (standard error at most "
        f"{0.5 / np.sqrt(subsets):.3f}). A prediction is calibrated where, over the sets, its mean meets the truth's. "
        "A set that decides a verdict near its threshold has more likely overestimated the effect (the winner's "
        "curse), so where few sets decide a verdict their predictions run high; no rule for the prediction avoids "
        "this at every effect size ([analysis.md](analysis.md#how-sure-the-replication-probability-and-the-seeds-"
        "needed)).",
        "",
        f"| verdict | sets deciding it | predicted P(same) at {size}: mean (range) | true P(same) at {size} | "
        "predicted − true |",
        "|---|---|---|---|---|",
    ]
    agree = 0
    for key, pairs in found.items():
        predicted, true = np.array(pairs).T
        gap = round(predicted.mean() - true.mean(), 2) + 0.0  # + 0.0: no "-0.00"
        agree += abs(gap) <= CALIBRATED
        lines.append(
            f"| {key} | {len(pairs)} of {len(sets)} | {predicted.mean():.2f} ({predicted.min():.2f}–"
            f"{predicted.max():.2f}) | {true.mean():.2f} | {gap:+.2f} |"
        )
    lines += ["", f"Within ±{CALIBRATED:g}: {agree} of {len(found)} verdicts.", ""]
    return lines


def coverage_section(name: str, jobs: pd.DataFrame, size: int) -> list[str]:
    """How often the CIs of disjoint sets of ``size`` seeds cover the value on all the seeds: claim 2's comparisons
    (their CIs at the claim's level) and each factor's levels against its most stable level on all the seeds (a
    comparison fixed in advance, at 95 %: ``level_comparison`` of one metric)."""
    full = Panel.from_jobs(jobs, 0.0, 200.0)
    sets = [Panel.from_jobs(s, 0.0, 200.0) for s in seed_sets(jobs, size)]
    hits: dict[str, list[bool]] = {}
    truth = {v.key: v.estimate[0] for v in claim_2(full, full.observed()) if v.key.startswith("claim 2: s_")}
    for panel in sets:
        for v in claim_2(panel, panel.observed()):
            if v.key in truth:
                hits.setdefault(f"claim 2's comparisons ({1 - PRIMARY_ALPHA:.1%} CIs)", []).append(
                    bool(v.low[0] <= truth[v.key] <= v.high[0])
                )
    ranked = {v.key: v for v in factor_comparisons(full, full.observed()) if v.descriptive}
    for factor in compared_factors(full):
        for metric, label in STABILITY.items():
            levels = ordered_levels(full.setups[factor])
            best = next(level for level in levels if ranked[rank_key(factor, level, label)].outcome[0] == "rank 1")
            for level in (level for level in levels if level != best):
                compare = functools.partial(level_comparison, factor=factor, a=level, b=best, metrics=[metric])
                (whole,) = compare(full, full.observed())
                for panel in sets:
                    (part,) = compare(panel, panel.observed())
                    covered = bool(part.low[0] <= whole.estimate[0] <= part.high[0])
                    hits.setdefault(f"{factor}: each level − the most stable, {label} (95 % CIs)", []).append(covered)
    lines = [
        f"### {name} episodes: do the CIs of {size} seeds cover the value on {full.n_seeds} seeds?",
        "",
        f"Each of the {len(sets)} disjoint sets of {size} seeds gives a CI for each comparison; the share of them "
        f"that hold the comparison's value on all {full.n_seeds} seeds. Every CI takes the seed as its unit. That "
        f"value has its own noise, about 1/√{full.n_seeds // size} of a set's, so a 95 % CI is expected to hold it "
        "in about 94 % of the sets. The range is the exact 95 % CI of the share (Clopper-Pearson; the comparisons "
        "of one set share its seeds, so it is a little narrow).",
        "",
        "| comparisons | CIs | covering | share [95 % CI] |",
        "|---|---|---|---|",
    ]
    for what, found in hits.items():
        interval = stats.binomtest(sum(found), len(found)).proportion_ci(0.95, method="exact")
        lines.append(
            f"| {what} | {len(found)} | {sum(found)} | {np.mean(found):.1%} [{interval.low:.1%}, {interval.high:.1%}] |"
        )
    return [*lines, ""]


def status(said: str, outcome: str, agree: int, sets: int, seeds: int, size: int) -> str:
    """Whether a conclusion (``said``) survives ``seeds`` seeds, on which the verdict is ``outcome`` and ``agree``
    of ``sets`` disjoint sets of ``size`` seeds agree with it."""
    if said != outcome:
        return f"a draw: {seeds} seeds say {outcome}"
    if agree >= 0.8 * sets:
        return "survives"
    return f"holds on {seeds} seeds, but {size} seeds do not show it reliably"


def survival(summaries: dict[str, dict], dqn: dict[str, dict], seeds: int, size: int) -> list[str]:
    """Which of the paper's conclusions (its claims, supported in the paper) survive all the seeds, and which of
    docs/beyond.md's (the verdicts of its 10-seed grids at 300 episodes, which are these grids' first 10 seeds)."""

    def line(what: str, said: str, s: dict) -> str:
        found = status(said, s["outcome"], s["agree"], s["sets"], seeds, size)
        return (
            f"- {what}: **{found}** ({s['outcome']} on {seeds} seeds; {s['agree']} of {s['sets']} disjoint sets of "
            f"{size} agree with that; the first {size} seeds said {s['first']})."
        )

    paper = [line(f"{key} (the paper: supported)", "supported", summaries["50"][key])
             for key in HEADLINES if key in summaries.get("50", {})]  # fmt: skip
    beyond = [line(f"300 episodes, {key} ({size} seeds: {summaries['300'][key]['first']})",
                   summaries["300"][key]["first"], summaries["300"][key])
              for key in HEADLINES if key in summaries.get("300", {})]  # fmt: skip
    beyond += [line(f"300 episodes, Double DQN vs DQN, {metric} ({size} seeds: {s['first']})", s["first"], s)
               for metric, s in dqn.items()]  # fmt: skip
    return [
        f"The paper's conclusions, at its 50 episodes, on {seeds} seeds:",
        "",
        *paper,
        "",
        f"docs/beyond.md's conclusions at 300 episodes, from grids of {size} seeds (seeds 0-{size - 1}: the same "
        f"runs as the first {size} seeds here), on {seeds} seeds:",
        "",
        *beyond,
    ]


def dqn_outcomes(ddqn: pd.DataFrame, dqn: pd.DataFrame) -> dict[str, str]:
    """metric -> the outcome of Double DQN against DQN on these runs (no resampling)."""
    panel = Panel.from_jobs(pd.concat([ddqn, dqn], ignore_index=True), 0.0, 200.0)
    return {v.key.rsplit(", ", 1)[1]: str(v.outcome[0]) for v in dqn_verdicts(panel)(panel, panel.observed())}


def dqn_section(ddqn: pd.DataFrame, dqn: pd.DataFrame, seeds: int, size: int) -> tuple[list[str], dict[str, dict]]:
    """Double DQN against DQN at 300 episodes on all seeds, on disjoint sets of ``size`` seeds, and as predicted
    from the first ``size``; and each metric's summary for ``survival``."""
    found = dqn_reliability(ddqn, dqn, 0.0, 200.0)
    first = dqn_reliability(seed_sets(ddqn, size)[0], seed_sets(dqn, size)[0], 0.0, 200.0)
    sets = [dqn_outcomes(a, b) for a, b in zip(seed_sets(ddqn, size), seed_sets(dqn, size), strict=True)]
    summary = {
        metric: {"outcome": r.outcome, "first": first[metric].outcome, "sets": len(sets),
                 "agree": sum(s[metric] == r.outcome for s in sets)}
        for metric, r in found.items()
    }  # fmt: skip
    lines = [
        f"## Double DQN against DQN at 300 episodes, {seeds} seeds, paired by seed",
        "",
        f"| metric | on {seeds} seeds: outcome | effect [CI], p | replication | disjoint sets of {size} "
        f"agreeing | first {size} seeds: outcome | predicted seeds for 0.8, 0.95 |",
        "|---|---|---|---|---|---|---|",
        *[
            f"| {metric} | {r.outcome} | {estimate_cell(r)} | {replication_cell(r)} | {summary[metric]['agree']} of "
            f"{len(sets)} | {first[metric].outcome} | {seeds_text(first[metric])} |"
            for metric, r in found.items()
        ],
        "",
        f"`true higher`: Double DQN (`agent.double=true`) higher than DQN; the effect is Double DQN's minus DQN's. "
        f"Paired t-tests over the {seeds} seeds (each seed's mean difference over the grid's setups), Bonferroni "
        "over the five metrics, with CIs at the same level.",
        "",
    ]
    return lines, summary


def auto_section(jobs: pd.DataFrame, wall: float, span: float, full: dict[str, dict]) -> list[str]:
    """What ``seeds=auto`` decided on the paper's grid at 50 episodes and at how many seeds (its report's
    decisions, from its own runs), beside the fixed-sample verdicts on all the seeds of the 50-episode grid."""
    seeds = int(jobs["seed"].nunique())
    section = sequential_section(decide_jobs(jobs, Plan()), Plan(), seeds)  # conf/seeds/auto.yaml's plan
    fixed = "; ".join(f"{key}: {full[key]['outcome']}" for key in HEADLINES if key in full)
    return [
        "## Seeds added until decided: `seeds=auto` at 50 episodes",
        "",
        f"`python -m src.train experiment=paper_grid seeds=auto` ran {seeds} seeds ({len(jobs)} runs): {wall:.0f} s "
        f"for the command here, {span:.0f} s from its first job's start to its last job's end. Its decisions, as "
        "its report gives them:",
        *section[1:],
        *([f"The fixed-sample verdicts on all the seeds of the 50-episode grid above: {fixed}.", ""] if fixed else []),
    ]


STUDY = "seeds-stability"  # the default study, confirmed on fresh seeds (hydra.sweeper.confirm)


def run_study(uri: str, experiment: str) -> None:
    """The default Optuna study (``hparams_search=stability``, its confirmation on) into ``<experiment>-study``,
    once: a study that has its trials already is not run again (that would add trials)."""
    storage = f"sqlite:///{Path(uri.removeprefix('sqlite:///')).parent / 'seeds-optuna.db'}"
    if not uri.startswith("sqlite:///"):
        storage = "sqlite:///" + str(PROJECT_ROOT / "mlruns" / "seeds-optuna.db")
    if completed_trials(storage, STUDY) == 0:
        run_train(uri, ["hparams_search=stability", f"hydra.sweeper.storage={storage}",
                        f"hydra.sweeper.study_name={STUDY}", f"mlflow.experiment={experiment}-study"])  # fmt: skip


def confirmation_section(uri: str, experiment: str) -> list[str]:
    """The study's top trials on fresh seeds: each trial's study value beside its value on the fresh seeds."""
    client, experiment_id = open_experiment(uri, f"{experiment}-study")
    runs = search_all(client, experiment_id, runs_filter(RunKind.CONFIRMATION, status="FINISHED", study_name=STUDY))
    rows = sorted(runs, key=lambda r: r.data.metrics["study_rank"])
    lines = [
        "## The Optuna winner on fresh seeds",
        "",
        f"`python -m src.train -m hparams_search=stability` (the default study, here named {STUDY}), then its top "
        "trials trained again on fresh seeds (`hydra.sweeper.confirm`, [optuna_confirm.md](optuna_confirm.md)): "
        "each trial's objective on its study seeds beside the same objective on seeds the study never used "
        "(Student's t CI over the fresh seeds).",
        "",
        "| study rank | trial | study value | fresh seeds: value [95 % CI] | change |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        m = r.data.metrics
        lines.append(
            f"| {int(m['study_rank'])} | {r.data.tags['trial_number']} | {m['study_value']:.4f} | "
            f"{m['fresh_value']:.4f} [{m['fresh_ci_low']:.4f}, {m['fresh_ci_high']:.4f}] | "
            f"{m['fresh_value'] - m['study_value']:+.4f} |"
        )
    if rows:
        best = max(rows, key=lambda r: r.data.metrics["fresh_value"])
        lines += ["", f"The confirmed winner is trial {best.data.tags['trial_number']} (study rank "
                  f"{int(best.data.metrics['study_rank'])})."]  # fmt: skip
    return [*lines, ""]


def generate(
    uri: str,
    experiment: str,
    out: Path,
    extra: list[str],
    seeds: int,
    size: int,
    sweeps: list[str],
    study: bool,
    auto: bool,
) -> Path:
    """Run the ``sweeps`` (names of SWEEPS; ``extra`` added to each) into ``experiment`` of the store ``uri`` with
    ``seeds`` seeds, with ``auto`` the grid with ``seeds=auto``, and with ``study`` the default Optuna study and its
    confirmation; read them back and write ``out/seeds.md``; the document's path."""
    unknown = set(sweeps) - set(SWEEPS)
    if unknown:
        raise ConfigError(f"unknown sweeps {sorted(unknown)}: choose among {list(SWEEPS)}")
    if any(override.split("=")[0].lstrip("+~") == "seed" for override in extra):
        raise ConfigError(f"extra sets the seeds, which this document sets itself: use seeds=N (now {seeds})")
    start = time.perf_counter()
    tasks = {name: [f"seed=range({seeds})", *SWEEPS[name], *extra] for name in sweeps}
    base = ["experiment=paper_grid", f"mlflow.experiment={experiment}"]
    walls = {name: run_train(uri, [*base, *task]) for name, task in tasks.items()}
    if auto:
        walls["seeds=auto"] = run_train(uri, [*base, *AUTO, *extra])
    if study:
        run_study(uri, experiment)
    client, experiment_id = open_experiment(uri, experiment)
    jobs, spans = {}, {}
    for name, task in tasks.items():
        _, jobs[name], spans[name] = sweep_tables(client, experiment_id, task, experiment)
    sections, summaries = [], {}
    for name in [n for n in sweeps if n.startswith("DDQN")]:
        text, summaries[name.split()[1]] = grid_section(name.split()[1], jobs[name], size)
        calibration = calibration_section(name.split()[1], jobs[name], size)
        sections += [*text, *calibration, *coverage_section(name.split()[1], jobs[name], size)]
    dqn: dict[str, dict] = {}
    if {"DDQN 300", "DQN 300"} <= set(jobs):
        text, dqn = dqn_section(jobs["DDQN 300"], jobs["DQN 300"], seeds, size)
        sections += text
    if auto:
        _, auto_jobs, auto_span = sweep_tables(client, experiment_id, [*AUTO, *extra], experiment)
        sections += auto_section(auto_jobs, walls["seeds=auto"], auto_span, summaries.get("50", {}))
    if study:
        sections += confirmation_section(uri, experiment)
    first = jobs[sweeps[0]]
    total = time.perf_counter() - start
    doc = [
        "# How many seeds does a stability verdict need?",
        "",
        f"Generated by `{command_line('src.seeds', extra=extra)}"
        + (f' "sweeps=[{", ".join(sweeps)}]"' if list(sweeps) != list(SWEEPS) else "")
        + (f" seeds={seeds} set_size={size}" if (seeds, size) != (100, 10) else "")
        + "`; do not edit by hand.",
        "",
        *provenance(),
        f"- Wall time of each sweep, first job's start to last job's end: "
        f"{', '.join(f'{name} {w:.0f} s' for name, w in spans.items())}. Generating this document took "
        f"{total:.0f} s ({', '.join(f'{name} {w:.0f} s' for name, w in walls.items())} per sweep command; a "
        "sweep already in the store is resumed, i.e. only read back).",
        f"- The grids: `experiment=paper_grid 'seed=range({seeds})'` ({len(first) // seeds} setups × "
        f"{seeds} seeds, {len(first)} runs each): {', '.join(sweeps)} episodes, MLflow experiment "
        f"`{experiment}`.",
        "",
        "## The method",
        "",
        "- **Every test and CI takes the seed as its unit**: a seed pairs its runs across setups (the same "
        "initial weights, exploration, sampling and start states), so its runs are not independent "
        "([analysis.md](analysis.md#statistics)). The paper's two claims are the primary verdicts (α = 0.05 "
        "shared between them); the factor comparisons in the sweeps' reports are exploratory (a false discovery "
        "rate); a draw of seeds serves every setup, and a seed drawn twice is never paired with itself in s_exp.",
        "- **Replication probability**: the predicted probability that an independent sweep of as many seeds "
        "gives the same verdict, from 1,000 two-stage draws (next item) of that many seeds. It carries the new "
        "sweep's own noise, so it is not the observed power that a plain bootstrap of the seeds would give.",
        "- **Predicted replication at n seeds** and **seeds needed**: bootstrapping n out of 10 seeds treats the "
        "10 as the whole population, so every verdict would look certain at n = 100. Each replicate is drawn in "
        "two stages instead: a population, weights w ~ Dirichlet(1, …, 1) over the observed seeds (Rubin's "
        "Bayesian bootstrap, a draw from the posterior of the seeds' distribution), then n seeds from it. The "
        "first stage carries the uncertainty of the effect, so the curve tends to the posterior probability of "
        "the verdict (assurance), not to 1. Seeds needed: the n from which on the curve stays at or above 0.8 "
        "(0.95), 200 resamples per n.",
        "- Its calibration is checked by simulation in `tests/test_replication.py`; below it is checked against "
        f"the {seeds} seeds themselves.",
        "",
        f"## The paper's claims on {seeds} seeds",
        "",
        *sections,
        "## What survives",
        "",
        *survival(summaries, dqn, seeds, size),
        "",
    ]
    return write_document(out / "seeds.md", doc, total)
