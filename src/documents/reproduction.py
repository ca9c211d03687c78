"""Regenerate docs/reproduction.md: the paper's grid rerun with its defaults, compared with the paper,
its claims tested, and its sensitivity to the details the paper leaves open.

    python -m src.reproduce ["extra=['seed=range(3)']"] [out=DIR] [mlflow.tracking_uri=URI]

``extra`` adds overrides to every sweep (e.g. ``seed=range(3)`` for a quick look); ``out`` is where the
document goes (default docs/); the keys are ``conf/reproduce.yaml``'s.

Runs ``python -m src.train experiment=paper_grid`` and one variant per open detail (each a sweep;
a sweep already finished in the store is resumed, i.e. skipped), then reads every sweep back from
MLflow and writes the document and its figures to docs/.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd

from src.analysis import metrics
from src.analysis.figures import paper_figures
from src.analysis.markdown import claims_section, format_ci, outcome_cell, reliability_section
from src.analysis.tables import assess
from src.analysis.verdicts import CLAIM_1, CLAIM_2
from src.documents.common import (
    command_line,
    provenance,
    run_train,
    sweep_tables,
    write_document,
)
from src.tracking.connection import open_experiment

PAPER = {
    "fig5_s_conv_by_batch_at_500": {10: 0.9545, 150: 0.9211},
    "fig5_s_conv_std": {10: 0.0141, 150: 0.0269},
    "fig7_s_exp_by_batch_at_500": {10: 0.949, 150: 0.9047},
    "fig6_s_conv_range_b10": (0.934, 0.9573),
    "fig6_s_conv_range_b50": (0.9146, 0.9373),
    "fig8_s_exp_range_b10": (0.9228, 0.9511),
    "fig8_s_exp_range_b50": (0.8801, 0.9176),
}
VARIANTS = {  # name -> (description, extra overrides)
    "paper defaults": ("the paper's values and our readings of its open details", []),
    "one Adam step per minibatch": (
        "`agent.fit_batch_size=null` instead of Keras' 32-sample chunks",
        ["agent.fit_batch_size=null"],
    ),
    "one Adam step per sample": (
        "`agent.fit_batch_size=1 agent.fit_targets=chunk`: Keras scripts that call `fit` once per sample inside "
        "the minibatch loop, predicting the targets again before each call (minibatch b is b Adam steps)",
        ["agent.fit_batch_size=1", "agent.fit_targets=chunk"],
    ),
    "linear temperature": ("`exploration.schedule=linear` instead of exponential", ["exploration.schedule=linear"]),
    "truncation as terminal": (
        "`env.truncation_as_terminal=true`: no bootstrap at the 200-step limit",
        ["env.truncation_as_terminal=true"],
    ),
    "sampling without replacement": (
        "`replay.with_replacement=false`; needs minibatch <= capacity, so the grid starts at capacity 150",
        ["replay.with_replacement=false", "replay.capacity=range(150,1000,50)"],
    ),
}


def by_batch_table(table: pd.DataFrame) -> list[str]:
    rows = table[table["capacity"] == 500].sort_values("batch")
    lines = ["| minibatch | s_conv ours [95 % CI] | s_conv paper | s_exp ours [95 % CI] | s_exp paper | learnings | "
             "mean return |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for _, r in rows.iterrows():
        b = int(r["batch"])
        p_conv = PAPER["fig5_s_conv_by_batch_at_500"].get(b)
        p_exp = PAPER["fig7_s_exp_by_batch_at_500"].get(b)
        lines.append(
            f"| {b} | {format_ci(r, 'convergence_stability', 'convergence_stability_mean')} | "
            f"{p_conv if p_conv else '–'} | {format_ci(r, 'experiment_stability', 'experiment_stability')} | "
            f"{p_exp if p_exp else '–'} | {r['learnings_mean']:.4f} | {r['mean_return']:.1f} |"
        )
    return lines


def capacity_ranges(table: pd.DataFrame) -> list[str]:
    lines = ["| minibatch | metric | ours: min – max over capacities | paper: min – max |", "|---|---|---|---|"]
    for batch in (10, 50):
        rows = table[table["batch"] == batch]
        for metric, column, key in [("s_conv", "convergence_stability_mean", "fig6_s_conv_range"),
                                    ("s_exp", "experiment_stability", "fig8_s_exp_range")]:  # fmt: skip
            low, high = PAPER[f"{key}_b{batch}"]
            lines.append(f"| {batch} | {metric} | {rows[column].min():.4f} – {rows[column].max():.4f} | "
                         f"{low} – {high} |")  # fmt: skip
    return lines


def capacity_curves(table: pd.DataFrame) -> list[str]:
    lines = ["| capacity | s_conv, minibatch 10 | s_exp, minibatch 10 | s_conv, minibatch 50 | s_exp, minibatch 50 |",
             "|---|---|---|---|---|"]  # fmt: skip
    for capacity, group in table.groupby("capacity"):
        cells = []
        for batch in (10, 50):
            row = group[group["batch"] == batch]
            if row.empty:
                cells += ["–", "–"]
                continue
            r = row.iloc[0]
            cells += [format_ci(r, "convergence_stability", "convergence_stability_mean"),
                      format_ci(r, "experiment_stability", "experiment_stability")]  # fmt: skip
        lines.append(f"| {capacity} | " + " | ".join(cells) + " |")
    return lines


def sensitivity(results: dict[str, tuple[pd.DataFrame, pd.DataFrame]]) -> list[str]:
    base = results["paper defaults"][0]
    lines = ["| variant | s_conv at capacity 500, minibatch 10 / 150 | s_exp at 500, 10 / 150 | Δ s_conv 10−150 | "
             "mean return 10 / 150 | claim 1 (replication) | claim 2 (replication) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, (table, jobs) in results.items():
        at = table[table["capacity"] == 500].set_index("batch")
        conv, exp, ret = at["convergence_stability_mean"], at["experiment_stability"], at["mean_return"]
        found = {r.verdict.key: r for r in assess(jobs, 0.0, 200.0)}
        claims = [outcome_cell(found.get(key)) for key in (CLAIM_1, CLAIM_2)]
        lines.append(
            f"| {name} | {conv[10]:.4f} / {conv[150]:.4f} | {exp[10]:.4f} / {exp[150]:.4f} | "
            f"{conv[10] - conv[150]:+.4f} | {ret[10]:.1f} / {ret[150]:.1f} | {claims[0]} | {claims[1]} |"
        )
    merged = base[["setup", "batch", "capacity", "convergence_stability_mean"]]
    lines += ["", "Mean absolute change of a setup's s_conv against the paper defaults, over the setups both grids "
              "have:", ""]  # fmt: skip
    for name, (table, _) in results.items():
        if name == "paper defaults":
            continue
        joined = merged.merge(table[["batch", "capacity", "convergence_stability_mean"]], on=["batch", "capacity"])
        change = (joined["convergence_stability_mean_x"] - joined["convergence_stability_mean_y"]).abs().mean()
        lines.append(f"- {name}: {change:.4f} over {len(joined)} setups")
    return lines


def confound(table: pd.DataFrame, jobs: pd.DataFrame) -> list[str]:
    per_job = np.array([metrics.convergence_stability(c, 0, 200) for c in jobs["returns"]])
    returns = np.array([c.mean() for c in jobs["returns"]])
    r = np.corrcoef(per_job, returns)[0, 1]
    lines = ["| minibatch | s_conv (mean over capacities) | learnings | mean return | final return |",
             "|---|---|---|---|---|"]  # fmt: skip
    for batch, group in table.groupby("batch"):
        lines.append(f"| {batch} | {group['convergence_stability_mean'].mean():.4f} | "
                     f"{group['learnings_mean'].mean():.4f} | {group['mean_return'].mean():.1f} | "
                     f"{group['final_return_mean'].mean():.1f} |")  # fmt: skip
    lines += ["", f"Across all {len(jobs)} runs, the correlation of a run's s_conv with its mean return is "
              f"r = {r:.2f}. Random play scores about 20 on CartPole."]  # fmt: skip
    return lines


def generate(uri: str, experiment: str, out: Path, extra: list[str]) -> Path:
    """Run the sweeps (``extra`` added to each) into ``experiment`` of the store ``uri``, read them back and write
    ``out/reproduction.md`` with its figures in ``out/reproduction/``; the document's path."""
    start = time.perf_counter()
    variants = {name: [*overrides, *extra] for name, (_, overrides) in VARIANTS.items()}
    base = ["experiment=paper_grid", f"mlflow.experiment={experiment}"]
    walls = {name: run_train(uri, [*base, *overrides]) for name, overrides in variants.items()}
    client, experiment_id = open_experiment(uri, experiment)
    found = {name: sweep_tables(client, experiment_id, overrides, experiment) for name, overrides in variants.items()}
    results = {name: (table, jobs) for name, (table, jobs, _) in found.items()}
    spans = {name: span for name, (_, _, span) in found.items()}
    table, jobs = results["paper defaults"]
    figures = out / "reproduction"
    shutil.rmtree(figures, ignore_errors=True)
    figures.mkdir(parents=True)
    paper_figures(table.drop(columns=["capacity", "batch"]), jobs, figures)
    total = time.perf_counter() - start
    found = assess(jobs, 0.0, 200.0)
    claims = [
        *claims_section(table.drop(columns=["capacity", "batch"]), jobs, 0.0, 200.0, {r.verdict.key: r for r in found}),
        "",
        *[line.replace("## ", "### ", 1) for line in reliability_section(found)],
    ]
    png = sorted(p.name for p in figures.glob("*.png"))
    doc = [
        "# Reproduction of Witte's DDQN stability study",
        "",
        f"Generated by `{command_line('src.reproduce', extra=extra)}`; do not edit by hand.",
        "",
        *provenance(),
        f"- Wall time of each sweep, from its first job's start to its last job's end: "
        f"{', '.join(f'{name} {w:.0f} s' for name, w in spans.items())}. Generating this document took "
        f"{total:.0f} s ({', '.join(f'{w:.0f}' for w in walls.values())} s per sweep command; a sweep already "
        "in the store is resumed, i.e. its jobs are skipped and only read back).",
        f"- The grid: `experiment=paper_grid` (19 capacities 50–950 × 4 minibatch sizes × 10 seeds × 50 episodes "
        f"of CartPole-v0){' with ' + ' '.join(extra) if extra else ''}: {len(jobs)} runs, MLflow "
        f"experiment `{experiment}`.",
        "",
        "95 % CIs: Student's t over seeds for s_conv; jackknife over seeds for s_exp. Every test takes the seed as "
        "its unit ([analysis.md](analysis.md#statistics)).",
        "",
        "## Our values beside the paper's",
        "",
        "Figures 5 and 7: stability against minibatch size at capacity 500 (the paper gives the endpoints).",
        "",
        *by_batch_table(table),
        "",
        "Figures 6 and 8: stability against capacity for minibatch 10 and 50.",
        "",
        *capacity_ranges(table),
        "",
        "Our capacity curves, with 95 % CIs:",
        "",
        *capacity_curves(table),
        "",
        "## The figures",
        "",
        *[f"![{name}](reproduction/{name})" for name in png],
        "",
        "## The two claims tested",
        "",
        *claims,
        "",
        "## Sensitivity to the paper's unstated details",
        "",
        *[f"- **{name}**: {description}" for name, (description, _) in VARIANTS.items()],
        "",
        *sensitivity(results),
        "",
        "## The stability–learning confound",
        "",
        'The paper\'s discussion notes that a curve which does not learn is "stable". Here is learning beside '
        "stability, per minibatch size (means over capacities and seeds):",
        "",
        *confound(table, jobs),
        "",
    ]
    return write_document(out / "reproduction.md", doc, total)
