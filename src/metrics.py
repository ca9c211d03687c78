"""Stability metrics of Witte's paper (section 4, Appendix A), as pure numpy functions.

Every function takes returns normalised by the paper's bounds ``[r_min, r_max]``
(for CartPole-v0, 0 and 200) and raises ``ValueError`` on bad input.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.distance import pdist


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


def clip_to_bounds(returns: ArrayLike, r_min: float, r_max: float) -> tuple[NDArray[np.float64], int]:
    """Returns clipped to ``[r_min, r_max]`` and how many lay outside. For envs without hard return bounds
    (LunarLander's shaping is unbounded) the metrics use the clipped curve, and runs record the count."""
    _check_bounds(r_min, r_max)
    array = np.asarray(returns, dtype=np.float64)
    if np.isnan(array).any():
        raise ValueError("returns must not be NaN")
    outside = int(np.count_nonzero((array < r_min) | (array > r_max)))
    return np.clip(array, r_min, r_max), outside


def diverged_episode(*curves: ArrayLike) -> int:
    """The first episode (1-based) in which any of the per-episode ``curves`` (loss, Q-values) is not finite:
    the agent diverged there. 0 if it never did."""
    bad = ~np.isfinite(np.vstack([np.asarray(c, dtype=np.float64) for c in curves])).all(axis=0)
    return int(np.argmax(bad)) + 1 if bad.any() else 0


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
    return 1.0 - pdist(array, metric="cityblock") / d_max  # sum_e |R_k,e - R_l,e| for k < l, combinations order


def experiment_stability(curves: ArrayLike, r_min: float, r_max: float) -> float:
    """Eqs. 7-9 for m >= 2 runs: the mean of the pairwise values; for two runs exactly eq. 9."""
    return float(pairwise_experiment_stability(curves, r_min, r_max).mean())


# Reliability metrics of Chan et al., "Measuring the Reliability of Reinforcement Learning
# Algorithms" (ICLR 2020; google-research/rl-reliability-metrics), for per-episode curves.
# Lower is more reliable for the dispersion metrics; for the risk (CVaR) metrics of
# differences and final returns, higher is better, for drawdowns lower is better.


def _cvar_lower(values: NDArray[np.float64], alpha: float) -> float:
    """Conditional value at risk: the mean of the worst (lowest) alpha-fraction of values, at least one."""
    if not 0 < alpha <= 1:
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")
    ordered = np.sort(values)
    return float(ordered[: max(1, int(np.ceil(alpha * len(ordered))))].mean())


def _iqr(values: NDArray[np.float64], axis: int | None = None) -> NDArray[np.float64]:
    q75, q25 = np.percentile(values, [75, 25], axis=axis)
    return q75 - q25


def dispersion_across_time(returns: ArrayLike, r_min: float, r_max: float, window: int = 10) -> float:
    """Chan et al. DT: the IQR of the detrended curve (first differences) in sliding windows, averaged over windows."""
    diffs = np.diff(_as_curves(returns, 1, r_min, r_max))
    if not 2 <= window <= len(diffs):
        raise ValueError(f"window must be in [2, episodes - 1 = {len(diffs)}], got {window}")
    windows = np.lib.stride_tricks.sliding_window_view(diffs, window)
    return float(_iqr(windows, axis=1).mean())


def short_term_risk(returns: ArrayLike, r_min: float, r_max: float, alpha: float = 0.05) -> float:
    """Chan et al. SRT: the CVaR of the first differences (the mean of the worst alpha-fraction of changes)."""
    return _cvar_lower(np.diff(_as_curves(returns, 1, r_min, r_max)), alpha)


def max_drawdown(returns: ArrayLike, r_min: float, r_max: float) -> float:
    """Chan et al. LRT: the largest drop below the running maximum, max_t (max_{s<=t} R_s - R_t)."""
    curve = _as_curves(returns, 1, r_min, r_max)
    return float((np.maximum.accumulate(curve) - curve).max())


def drawdown_risk(returns: ArrayLike, r_min: float, r_max: float, alpha: float = 0.05) -> float:
    """Chan et al. LRT as CVaR: the mean of the largest alpha-fraction of drawdowns (higher is riskier)."""
    curve = _as_curves(returns, 1, r_min, r_max)
    drawdowns = np.maximum.accumulate(curve) - curve
    return -_cvar_lower(-drawdowns, alpha)


def dispersion_across_runs(
    curves: ArrayLike, r_min: float, r_max: float, low_pass: float | None = None
) -> NDArray[np.float64]:
    """Chan et al. DR: the IQR across runs at each episode; ``low_pass`` (0 < f < 0.5 cycles/episode)
    first smooths each curve with a 2nd-order Butterworth filter (scipy.signal.filtfilt)."""
    array = _as_curves(curves, 2, r_min, r_max)
    if low_pass is not None:
        from scipy.signal import butter, filtfilt

        if not 0 < low_pass < 0.5:
            raise ValueError(f"low_pass must be in (0, 0.5) cycles per episode, got {low_pass}")
        b, a = butter(2, low_pass / 0.5)
        array = filtfilt(b, a, array, axis=1, padlen=min(array.shape[1] - 1, 3 * max(len(a), len(b))))
    return _iqr(array, axis=0)


def risk_across_runs(curves: ArrayLike, r_min: float, r_max: float, alpha: float = 0.05, last: int = 1) -> float:
    """Chan et al. RR: the CVaR across runs of final performance (mean of each run's last ``last`` returns)."""
    array = _as_curves(curves, 2, r_min, r_max)
    if not 1 <= last <= array.shape[1]:
        raise ValueError(f"last must be in [1, episodes], got {last}")
    return _cvar_lower(array[:, -last:].mean(axis=1), alpha)


def final_return(returns: ArrayLike, r_min: float, r_max: float, last: int = 5) -> float:
    """The mean of the last ``last`` returns."""
    curve = _as_curves(returns, 1, r_min, r_max)
    if not 1 <= last <= len(curve):
        raise ValueError(f"last must be in [1, episodes], got {last}")
    return float(curve[-last:].mean())


def normalized_auc(returns: ArrayLike, r_min: float, r_max: float) -> float:
    """Area under the curve normalised to [0, 1]: the mean of (R - R_min) / (R_max - R_min)."""
    curve = _as_curves(returns, 1, r_min, r_max)
    return float(((curve - r_min) / (r_max - r_min)).mean())


def iqm(values: ArrayLike) -> float:
    """Interquartile mean (Agarwal et al. 2021): the mean of the middle 50 %, scipy.stats.trim_mean(x, 0.25)."""
    from scipy.stats import trim_mean

    array = np.asarray(values, dtype=np.float64).ravel()
    if array.size == 0 or not np.all(np.isfinite(array)):
        raise ValueError("iqm needs finite values")
    return float(trim_mean(array, 0.25))
