"""Matplotlib figures, saved as PNG (the Agg backend: no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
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
