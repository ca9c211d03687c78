"""Matplotlib figures, saved as PNG (the Agg backend: no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from numpy.typing import ArrayLike  # noqa: E402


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


def learning_curves(curves: np.ndarray, seeds: list[int], path: Path) -> Path:
    """Figures 1-2: the learning curves of one setup's seeds."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    episodes = np.arange(1, curves.shape[1] + 1)
    labelled = len(seeds) <= 12  # more seeds than that: a legend would hide the curves
    for seed, curve in zip(seeds, curves, strict=True):
        ax.plot(episodes, curve, lw=1 if labelled else 0.6, alpha=1 if labelled else 0.4, label=f"seed {seed}")
    ax.set(xlabel="episode", ylabel="return", title=None if labelled else f"{len(seeds)} seeds")
    if labelled:
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def replication_curves(curves: dict[str, pd.Series], n_seeds: int, path: Path) -> Path:
    """Predicted P(same verdict) against the number of seeds, one line per verdict; the sweep's own seeds and
    the 0.8 and 0.95 targets marked."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key, curve in curves.items():
        ax.plot(curve.index, curve.to_numpy(), marker="o", ms=3, lw=1.2, label=key)
    for target in (0.8, 0.95):
        ax.axhline(target, color="grey", lw=0.8, ls="--")
    ax.axvline(n_seeds, color="black", lw=0.8, ls=":", label=f"this sweep: {n_seeds} seeds")
    ax.set(xscale="log", xlabel="seeds", ylabel="P(same verdict)", ylim=(0, 1.02), title="Replication by seeds")
    ax.legend(fontsize=6, loc="lower left", bbox_to_anchor=(1.01, 0.0))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
