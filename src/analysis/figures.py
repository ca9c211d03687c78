"""Matplotlib figures, saved as PNG (the Agg backend: no screen needed)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from numpy.typing import ArrayLike  # noqa: E402

from src.tracking.run_schema import NAMED_ALWAYS  # noqa: E402

# The paper's figures' grid points (section 5): figures 5 and 7 at capacity 500, figures 6 and 8 at minibatch 10
# and 50, and figures 1-2 of its preferred setup (capacity 500, minibatch 10).
PAPER_CAPACITY = 500
PAPER_MINIBATCHES = (10, 50)
PREFERRED_SETUP = (500, 10)


def learning_curve(returns: ArrayLike, path: Path, title: str = "") -> Path:
    """Return per episode, increases and decreases coloured as in the paper's figure 1."""
    curve = np.asarray(returns, dtype=float)
    episodes = np.arange(1, len(curve) + 1)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    rising = np.diff(curve) >= 0
    for k in range(len(curve) - 1):
        ax.plot(episodes[k : k + 2], curve[k : k + 2], color="tab:blue" if rising[k] else "tab:orange", lw=1.5)
    ax.set(xlabel="episode", ylabel="return", title=title)
    ax.title.set_fontsize(9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def stability_lines(table, x: str, mean_column: str, filename: str, folder: Path, xlabel: str) -> Path:
    """Mean line and ±std band of a stability metric against x, one line per other setting (figures 5-8)."""
    std_column = mean_column.removesuffix("_mean") + "_std"
    data = table.sort_values(x)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(data[x], data[mean_column], color="tab:blue", marker="o", ms=3, label="mean over seeds")
    ax.fill_between(
        data[x], data[mean_column] - data[std_column], data[mean_column] + data[std_column], alpha=0.25, label="± std"
    )
    base = mean_column.removesuffix("_mean")
    if f"{base}_ci_low" in data:
        ax.plot(data[x], data[f"{base}_ci_low"], color="tab:blue", ls="--", lw=0.8, label="95 % CI of the mean")
        ax.plot(data[x], data[f"{base}_ci_high"], color="tab:blue", ls="--", lw=0.8)
    ax.set(xlabel=xlabel, ylabel=base.replace("_", " "))
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / filename, dpi=100)
    plt.close(fig)
    return folder / filename


def variant_lines(tables: dict, x: str, mean_column: str, path: Path, xlabel: str) -> Path:
    """A stability metric against x for several sweeps (name -> setups table), each with its 95 % CI band."""
    base = mean_column.removesuffix("_mean")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, table in tables.items():
        data = table.sort_values(x)
        (line,) = ax.plot(data[x], data[mean_column], marker="o", ms=3, label=name)
        if f"{base}_ci_low" in data:
            ax.fill_between(data[x], data[f"{base}_ci_low"], data[f"{base}_ci_high"], color=line.get_color(), alpha=0.2)
    ax.set(xlabel=xlabel, ylabel=base.replace("_", " "), title="mean over seeds, 95 % CI band")
    ax.title.set_fontsize(9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def learnings_vs_instability(table, path: Path) -> Path:
    """Figure 9: learnings against instability (1 - convergence stability) per setup, by minibatch size."""
    fig, ax = plt.subplots(figsize=(5, 4))
    for batch, group in table.groupby("batch"):
        ax.scatter(1 - group["convergence_stability_mean"], group["learnings_mean"], s=14, label=f"minibatch {batch}")
    ax.set(xlabel="instability (1 - convergence stability)", ylabel="learnings")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class CurveAxis:
    """Where a curve's points lie: at ``steps`` (None: episodes 1, 2, ...), named ``label``."""

    label: str = "episode"
    steps: np.ndarray | None = None


EPISODES = CurveAxis()


def learning_curves(curves: np.ndarray, seeds: list[int], path: Path, x: CurveAxis = EPISODES, setup: str = "") -> Path:
    """Figures 1-2: the learning curves of one setup's seeds, on the axis ``x``; ``setup`` names it in the title."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    at = np.arange(1, curves.shape[1] + 1) if x.steps is None else x.steps
    labelled = len(seeds) <= 12  # more seeds than that: a legend would hide the curves
    for seed, curve in zip(seeds, curves, strict=True):
        ax.plot(at, curve, lw=1 if labelled else 0.6, alpha=1 if labelled else 0.4, label=f"seed {seed}")
    ax.set(xlabel=x.label, ylabel="return")
    ax.set_title(f"{setup}: {len(seeds)} seeds" if setup else f"{len(seeds)} seeds", fontsize=9)
    if labelled:
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def replication_curves(curves: dict[str, pd.Series], n_seeds: int, path: Path, primary: set[str]) -> Path:
    """Predicted P(same verdict) for a new sweep of n seeds, one line per verdict: the ``primary`` ones in colour
    with short labels (the full names are in verdicts.csv), the others as thin grey lines; the sweep's own seeds
    and the 0.8 and 0.95 targets marked."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    others = [curve for key, curve in curves.items() if key not in primary]
    for curve in others:
        ax.plot(curve.index, curve.to_numpy(), color="0.75", lw=0.6, zorder=1)
    if others:
        ax.plot([], [], color="0.75", lw=0.6, label=f"{len(others)} exploratory verdicts")
    for key, curve in curves.items():
        if key in primary:
            ax.plot(curve.index, curve.to_numpy(), marker="o", ms=3, lw=1.4, label=short_label(key), zorder=2)
    for target in (0.8, 0.95):
        ax.axhline(target, color="grey", lw=0.8, ls="--")
    ax.axvline(n_seeds, color="black", lw=0.8, ls=":", label=f"this sweep: {n_seeds} seeds")
    ax.set(xscale="log", xlabel="seeds of the new sweep", ylabel="P(same verdict)", ylim=(0, 1.02))
    ax.set_title("P(same verdict): how likely a new sweep of n seeds is to give this sweep's verdict", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def short_label(key: str, width: int = 40) -> str:
    """A verdict's key, shortened for a legend: "claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"
    -> "claim 2: s_conv, minibatch 10 vs 50"; "claim 2: minibatch 10 is the most stable" -> "claim 2, as a whole"."""
    label = key.split(" (")[0].replace(": minibatch explains more variance than capacity", "")
    if label.startswith("claim ") and "," not in label:  # a claim as a whole, not one of its parts
        label = label.split(":")[0] + ", as a whole"
    return label if len(label) <= width else label[: width - 1] + "…"


def factor_levels(factor: str, levels: pd.DataFrame, path: Path) -> Path:
    """One panel per stability metric: each level's mean over its seeds with its 95 % CI, the most stable level
    filled (``levels``: metric, level, mean, low, high, best; levels in order). Numeric levels on a numeric axis
    (logarithmic where they span more than a factor of 20), others evenly spaced."""
    metrics = list(dict.fromkeys(levels["metric"]))
    fig, axes = plt.subplots(1, len(metrics), figsize=(4 * len(metrics), 3.3), squeeze=False)
    for ax, metric in zip(axes[0], metrics, strict=True):
        data = levels[levels["metric"] == metric]
        names = None
        try:
            x = data["level"].astype(float).to_numpy()
            log = x.min() > 0 and x.max() / x.min() > 20
        except ValueError:
            x, log, names = np.arange(len(data), dtype=float), False, list(data["level"])
        error = np.vstack([data["mean"] - data["low"], data["high"] - data["mean"]]).clip(min=0)
        ax.errorbar(x, data["mean"], yerr=np.nan_to_num(error), color="tab:blue", marker="o", ms=4, capsize=3, lw=1)
        best = data["best"].to_numpy(dtype=bool)
        ax.plot(x[best], data["mean"].to_numpy()[best], "o", ms=9, mfc="none", color="tab:red", label="most stable")
        ax.set(xlabel=factor, ylabel=metric, xscale="log" if log else "linear")
        if names is not None:  # after the scale, which would reset them
            ax.set_xticks(x, names, rotation=30, fontsize=7)
        ax.legend(fontsize=7)
    fig.suptitle("mean over the level's seeds (each seed's mean over the level's setups), 95 % t CI", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def paper_figures(table: pd.DataFrame, jobs: pd.DataFrame, folder: Path, x: CurveAxis = EPISODES) -> None:
    """The paper's figures where the sweep has their grid points: 5 and 7 (stability vs minibatch at capacity
    ``PAPER_CAPACITY``), 6 and 8 (vs capacity at each of ``PAPER_MINIBATCHES``), 9, and 1-2 (the learning curves of
    the paper's preferred setup, ``PREFERRED_SETUP``, or else of the first setup, on the axis ``x``)."""
    if all(key in table for key in NAMED_ALWAYS):
        table = table.assign(capacity=table[NAMED_ALWAYS[0]].astype(int), batch=table[NAMED_ALWAYS[1]].astype(int))
        for name, mean_column in [
            ("convergence_stability", "convergence_stability_mean"),
            ("experiment_stability",) * 2,
        ]:
            if mean_column not in table:
                continue
            at_capacity = table[table["capacity"] == PAPER_CAPACITY]
            if at_capacity["batch"].nunique() >= 2:
                stability_lines(at_capacity, "batch", mean_column, f"{name}_vs_minibatch.png", folder, "minibatch size")
            for batch in PAPER_MINIBATCHES:
                lines = table[table["batch"] == batch]
                if lines["capacity"].nunique() >= 2:
                    filename = f"{name}_vs_capacity_b{batch}.png"
                    stability_lines(lines, "capacity", mean_column, filename, folder, "replay buffer size")
        capacity, batch = PREFERRED_SETUP
        preferred = table[(table["capacity"] == capacity) & (table["batch"] == batch)]
    else:
        table, preferred = table.assign(batch="all"), table.iloc[:0]
    learnings_vs_instability(table, folder / "learnings_vs_instability.png")
    setup = (preferred if len(preferred) else table).iloc[0]["setup"]
    seeds = jobs[jobs["setup"] == setup].sort_values("seed")
    params = seeds.iloc[0]["params"]
    varied = [k for k in params if jobs["params"].map(lambda p, k=k: p.get(k)).nunique() > 1]  # what names the setup
    title = ", ".join(f"{k}={params[k]}" for k in varied) or "the sweep's one setup"
    returns = np.stack(seeds["returns"].to_list())
    learning_curves(returns, seeds["seed"].to_list(), folder / "learning_curves.png", x, title)
