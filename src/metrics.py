"""Stability metrics of Witte's paper (section 4, Appendix A), as pure numpy functions.

Every function takes returns normalised by the paper's bounds ``[r_min, r_max]``
(for CartPole-v0, 0 and 200) and raises ``ValueError`` on bad input.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def _check_bounds(r_min: float, r_max: float) -> None:
    if not (np.isfinite(r_min) and np.isfinite(r_max)) or r_max <= r_min:
        raise ValueError(f"need finite bounds with r_min < r_max, got r_min={r_min}, r_max={r_max}")


def _as_curves(curves: ArrayLike | Sequence[ArrayLike], ndim: int, r_min: float, r_max: float) -> NDArray[np.float64]:
    _check_bounds(r_min, r_max)
    try:
        array = np.asarray(curves, dtype=np.float64)
    except (ValueError, TypeError) as error:
        raise ValueError(f"learning curves must be numbers of equal length (ragged input?): {error}") from None
    if array.ndim != ndim:
        shape = "one curve (1-D)" if ndim == 1 else "several curves of equal length (2-D: runs x episodes)"
        raise ValueError(f"expected {shape}, got an array of shape {array.shape}")
    if array.shape[-1] < 2:
        raise ValueError(f"a learning curve needs at least 2 episodes, got {array.shape[-1]}")
    if not np.all(np.isfinite(array)):
        raise ValueError("learning curves contain NaN or inf")
    if array.min() < r_min or array.max() > r_max:
        raise ValueError(
            f"returns must lie in [r_min, r_max] = [{r_min}, {r_max}], got values in [{array.min()}, {array.max()}]"
        )
    return array


def max_instability(n_episodes: int, r_min: float, r_max: float) -> float:
    """Eq. 5: i_max = floor(n / 2) * (R_max - R_min), reached when R_max and R_min alternate."""
    return (n_episodes // 2) * (r_max - r_min)


def convergence_stability(returns: ArrayLike, r_min: float, r_max: float) -> float:
    """Eqs. 4-6: s_conv = 1 - i_actual / i_max, with i_actual the sum of all decreases.

    1 for a curve that never decreases, 0 for one alternating between R_max and R_min.
    """
    curve = _as_curves(returns, 1, r_min, r_max)
    steps = np.diff(curve)
    i_actual = -steps[steps < 0].sum()
    return float(1.0 - i_actual / max_instability(curve.size, r_min, r_max))


def learnings(returns: ArrayLike, r_min: float, r_max: float) -> float:
    """Appendix A: the sum of all increases of a curve over the same maximum i_max (eq. 5).

    Identity: ``learnings - (1 - convergence_stability) == (R_n - R_1) / i_max``,
    because increases minus decreases telescope to the net change. So the sum of
    s_conv and learnings only measures net progress.
    """
    curve = _as_curves(returns, 1, r_min, r_max)
    steps = np.diff(curve)
    return float(steps[steps > 0].sum() / max_instability(curve.size, r_min, r_max))


def pairwise_experiment_stability(curves: ArrayLike, r_min: float, r_max: float) -> NDArray[np.float64]:
    """Eqs. 7-9 for every pair of runs (k < l): 1 - sum_e |R_k,e - R_l,e| / d_max, d_max = n (R_max - R_min).

    ``curves`` is runs x episodes with at least 2 runs. The pairs come in
    ``itertools.combinations`` order. The paper's mean ± std of experiment
    stability is ``values.mean()`` and ``values.std()`` of the returned array.
    """
    array = _as_curves(curves, 2, r_min, r_max)
    if array.shape[0] < 2:
        raise ValueError(f"experiment stability needs at least 2 runs, got {array.shape[0]}")
    d_max = array.shape[1] * (r_max - r_min)
    pairs = combinations(range(len(array)), 2)
    return np.array([1.0 - np.abs(array[a] - array[b]).sum() / d_max for a, b in pairs])


def experiment_stability(curves: ArrayLike, r_min: float, r_max: float) -> float:
    """Eqs. 7-9 for m >= 2 runs: the mean of the pairwise values; for two runs exactly eq. 9."""
    return float(pairwise_experiment_stability(curves, r_min, r_max).mean())
