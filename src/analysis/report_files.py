"""The report's files in a folder: setups.csv, runs.csv, verdicts.csv, report.md and the figures."""

from __future__ import annotations

import functools
import operator
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

from src.analysis.figures import EPISODES, CurveAxis, factor_levels, paper_figures, replication_curves
from src.analysis.markdown import divergence_note, markdown_report
from src.analysis.parallel import parallel_map
from src.analysis.replication import Reliability
from src.analysis.replication import table as reliability_table
from src.analysis.sequential import Decision, Plan, decide_jobs, sequential_columns, sequential_section
from src.analysis.tables import assess, diverged_left_out, level_estimates, run_table
from src.analysis.verdicts import FACTOR_PREFIX, MARGINS
from src.tracking.run_schema import NAMED_ALWAYS, slug


def write_outputs(
    table: pd.DataFrame,
    jobs: pd.DataFrame,
    folder: Path,
    r_min: float,
    r_max: float,
    notes: Sequence[str] = (),
    skipped: pd.DataFrame | None = None,
    plan: Plan | None = None,
    margins: Mapping[str, float] = MARGINS,
    x: CurveAxis = EPISODES,
) -> tuple[list[Reliability], list[Decision]]:
    """setups.csv (tidy: the params that vary, and the metrics), runs.csv (each run's own metrics, and the runs
    ``skipped`` with the reason), verdicts.csv (every verdict with its replication probability and the seeds it
    needs), report.md (CIs and the verdicts, after the ``notes``), figures, drawn in parallel (power.png: each
    verdict's predicted replication by seeds; factor_<param>.png: each varied param's levels); the diverged runs are
    left out of the setups' metrics and the figures but their count and rate, and count at the worst value in the
    verdicts (``Panel.from_jobs``). With a ``plan`` (``seeds=auto``), the seeds at which each verdict was decided,
    or that it is open, in both; ``margins``: each metric's equivalence margin; ``x``: where the curves' points lie
    (the learning curves' axis). Returns the verdicts and the sequential decisions."""
    folder.mkdir(parents=True, exist_ok=True)
    params = list(jobs["params"].iloc[0])
    constant = [c for c in params if c not in NAMED_ALWAYS and table[c].nunique() == 1 and len(table) > 1]
    tidy = table.drop(columns=constant)
    tidy.to_csv(folder / "setups.csv", index=False)
    healthy = jobs[~jobs["diverged"]] if "diverged" in jobs else jobs
    run_table(healthy, [c for c in params if c not in constant], r_min, r_max, skipped).to_csv(
        folder / "runs.csv", index=False
    )
    found = assess(jobs, r_min, r_max, margins=margins)
    decisions = decide_jobs(jobs, plan, margins) if plan is not None else []
    sequential_columns(reliability_table(found), decisions).to_csv(folder / "verdicts.csv", index=False)
    text = markdown_report(tidy, healthy, [c for c in params if c not in constant], r_min, r_max, found)
    if plan is not None:
        text += "\n" + "\n".join(sequential_section(decisions, plan, int(jobs["seed"].nunique())))
    notes = list(notes)
    if len(healthy) < len(jobs):
        notes.append(divergence_note(len(jobs) - len(healthy), diverged_left_out(jobs, found, r_min, r_max, margins)))
    if notes:
        text = text.replace("\n\n", "\n\n" + "\n\n".join(notes) + "\n\n", 1)
    (folder / "report.md").write_text(text)
    figures = [functools.partial(paper_figures, table, healthy, folder, x)]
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
