"""Stability metrics of Witte's paper (section 4, Appendix A), as pure numpy functions.

Every function takes returns normalised by the paper's bounds ``[r_min, r_max]``
(for CartPole-v0, 0 and 200) and raises ``ValueError`` on bad input.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.distance import pdist, squareform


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


def _end_window(n_episodes: int) -> int:
    """Episodes averaged at each end of a curve by the learning-aware metrics: a tenth, at least one."""
    return max(1, n_episodes // 10)


def net_gain(returns: ArrayLike, r_min: float, r_max: float) -> float:
    """(mean of the last k returns - mean of the first k) / (R_max - R_min), k = max(1, n // 10): how much higher
    a curve ends than it began, in units of the return range. Averaging k episodes at each end keeps one
    lucky or unlucky episode from deciding it."""
    curve = _as_curves(returns, 1, r_min, r_max)
    k = _end_window(curve.size)
    return float((curve[-k:].mean() - curve[:k].mean()) / (r_max - r_min))


def stable_gain(returns: ArrayLike, r_min: float, r_max: float) -> float:
    """Learning-aware stability: max(0, ``net_gain``) x s_conv (eqs. 4-6), in [0, 1].

    Builds on the paper's convergence stability and its stated direction (section 6: integrate learnings into
    the metrics): s_conv alone scores a flat curve as stable, so it is weighted by what the curve gained. A
    curve that ends no higher than it began scores 0, however smooth (random play, a collapse); one that climbs
    from R_min to R_max without a decrease scores 1; a climb with drops scores its gain times its s_conv.
    """
    return max(0.0, net_gain(returns, r_min, r_max)) * convergence_stability(returns, r_min, r_max)


def progress_retention(returns: ArrayLike, r_min: float, r_max: float) -> float:
    """Learning-aware convergence stability: how much of its movement a curve keeps, ``net_gain`` x (R_max -
    R_min) / max(sum of increases, sum of decreases), in [-1, 1]; 0 for a constant curve.

    Builds on eq. 4 and Appendix A: with single-episode ends (k = 1) and a curve that ends higher, it is
    1 - i_actual / l_actual, the decreases i_actual of eq. 4 over the increases l_actual of the learnings
    (their difference telescopes to R_n - R_1). 1 for a curve that only rises; about 0 for noise around a
    flat level (every rise is given back); -1 for one that only falls. Unlike s_conv it does not divide by
    i_max, so it does not saturate near 1 for every curve. (The window means of ``net_gain`` cannot move
    more than the larger sum, so the value stays in [-1, 1].)
    """
    curve = _as_curves(returns, 1, r_min, r_max)
    steps = np.diff(curve)
    moved = max(steps[steps > 0].sum(), -steps[steps < 0].sum())
    return 0.0 if moved == 0 else float(net_gain(curve, r_min, r_max) * (r_max - r_min) / moved)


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


def experiment_stability_leave_one_out(curves: ArrayLike, r_min: float, r_max: float) -> NDArray[np.float64]:
    """Eqs. 7-9 on the runs but run k, for each k (m >= 3 runs): the mean over the pairs without k, from one
    pass over the pairs (the sum of all pairs less k's row, over C(m - 1, 2)), not m passes."""
    square = squareform(pairwise_experiment_stability(curves, r_min, r_max))  # the diagonal 0
    m = len(square)
    if m < 3:
        raise ValueError(f"experiment stability without one run needs at least 3 runs, got {m}")
    return (square.sum() / 2 - square.sum(axis=1)) / ((m - 1) * (m - 2) / 2)


# Reliability metrics of Chan et al., "Measuring the Reliability of Reinforcement Learning
# Algorithms" (ICLR 2020), ported from google-research/rl-reliability-metrics
# (rl_reliability_metrics/metrics/metric_utils.py and metrics_online.py) for per-episode curves:
# the reference's timepoints are the episodes 1..n, so its differences delta_R / delta_t are plain
# differences. Lower is more reliable for the dispersion metrics and drawdowns; for the CVaR of
# differences and of returns across runs, higher is better (the reference's ``bigger_is_better``).
# The metrics take ``baseline`` as the reference's classes do: None (no normalisation, the
# reference's default), a number to divide by, or "curve_range" (see ``curve_range``; the
# reference's example config uses it); only max_drawdown's is subtracted, as in its ``MaxDrawdown``.
# A zero divisor gives nan or inf, as in the reference (after a low-pass filter we give nan where
# the reference's percentile, sorting nan last, may give a number).

Tail = Literal["lower", "upper"]
Baseline = float | Literal["curve_range"] | None
_FILTER_ORDER = 8  # the reference's lowpass_filter: scipy.signal.butter(8, lowpass_thresh)


def cvar(values: ArrayLike, alpha: float = 0.05, tail: Tail = "lower") -> float:
    """The reference's ``compute_cvar``: the mean of the values at or below the alpha-percentile
    (``tail="lower"``), or at or above the (1 - alpha)-percentile (``"upper"``), with numpy's linear
    percentile. ``<=`` keeps every value tied with the threshold: on a plateau the tail is the plateau.

    The reference takes the percentile with ``scipy.stats.scoreatpercentile``, whose weighted mean can
    round a threshold between two tied values just past them (eight values of 200 at alpha 0.05 give
    199.99999999999997); it then drops the ties, or returns nan if all values are tied. numpy's
    percentile returns the tied value exactly, so this matches the reference except in those cases.
    """
    if not 0 < alpha <= 1:
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")
    if tail not in ("lower", "upper"):
        raise ValueError(f"tail must be 'lower' or 'upper', got {tail!r}")
    array = np.asarray(values, dtype=np.float64).ravel()
    if array.size == 0:
        raise ValueError("cvar needs at least one value")
    if tail == "lower":
        var = np.percentile(array, 100 * alpha)
        tail_values = array[array <= var]
    else:
        var = np.percentile(array, 100 * (1 - alpha))
        tail_values = array[array >= var]
    return float(tail_values.mean()) if tail_values.size else float("nan")


def curve_range(curves: ArrayLike) -> NDArray[np.float64]:
    """The reference's ``curve_range``: the 95th percentile of each curve minus its first value
    (one value per row of a 2-D array; a 0-d array for one curve)."""
    array = np.asarray(curves, dtype=np.float64)
    if array.ndim not in (1, 2) or array.shape[-1] == 0:
        raise ValueError(f"expected one curve or runs x episodes, got an array of shape {array.shape}")
    return np.percentile(array, 95, axis=-1) - array[..., 0]


def lowpass_filter(curves: ArrayLike, low_pass: float) -> NDArray[np.float64]:
    """The reference's ``lowpass_filter``: an 8th-order Butterworth low-pass run forwards and
    backwards (``scipy.signal.filtfilt``, padlen = min(n - 1, 3 max(len(a), len(b)))) along each curve.

    ``low_pass`` is the -3 dB cutoff in cycles per episode, in (0, 0.5); the reference's
    ``lowpass_thresh`` (a fraction of the Nyquist frequency) is ``2 * low_pass``. Like the reference,
    the filter is in (b, a) form, which loses accuracy below about ``low_pass = 0.01``.
    """
    from scipy.signal import butter, filtfilt

    if not 0 < low_pass < 0.5:
        raise ValueError(f"low_pass must be in (0, 0.5) cycles per episode, got {low_pass}")
    array = np.asarray(curves, dtype=np.float64)
    b, a = butter(_FILTER_ORDER, 2 * low_pass)
    return filtfilt(b, a, array, axis=-1, padlen=min(array.shape[-1] - 1, 3 * max(len(a), len(b))))


def iqr(values: ArrayLike, axis: int | None = None) -> NDArray[np.float64]:
    """The interquartile range with linear percentiles, as ``scipy.stats.iqr`` computes it (numpy's percentile
    directly: scipy's wrapper costs about 1 ms a call, which the report pays thousands of times)."""
    high, low = np.percentile(values, [75, 25], axis=axis)
    return high - low


def iqr_leave_one_out(values: ArrayLike) -> NDArray[np.float64]:
    """``iqr(values without row k, axis=0)`` for each row k (at least 3 rows), from one sort: the linear
    percentile of the m - 1 values left lies between two of the m sorted ones, which ones set by whether k's
    rank is below, at or above them."""
    array = np.asarray(values, dtype=np.float64)
    m = len(array)
    if m < 3:
        raise ValueError(f"an IQR without one row needs at least 3 rows, got {m}")
    order = np.argsort(array, axis=0, kind="stable")
    ranks = np.empty_like(order)
    np.put_along_axis(ranks, order, np.arange(m).reshape(-1, *(1,) * (array.ndim - 1)), axis=0)
    ordered = np.take_along_axis(array, order, axis=0)
    found = []
    for q in (75, 25):
        position = q / 100 * (m - 2)  # in the m - 1 values left
        i = int(position)  # at most m - 3
        fraction = position - i
        # the left-out rank above i + 1, at i + 1, or at most i: the values at i and i + 1 of those left
        low = np.where(ranks > i, ordered[i], ordered[i + 1])
        high = np.where(ranks > i + 1, ordered[i + 1], ordered[i + 2])
        found.append(low + fraction * (high - low))
    return found[0] - found[1]


def _divisors(array: NDArray[np.float64], baseline: Baseline) -> NDArray[np.float64]:
    """One divisor per curve (rows of ``array``) for the reference's ``baseline`` argument."""
    if baseline is None:
        return np.ones(array.shape[:-1])
    if isinstance(baseline, str):
        if baseline != "curve_range":
            raise ValueError(f"baseline must be None, a number or 'curve_range', got {baseline!r}")
        return curve_range(array)
    if not np.isfinite(baseline) or baseline == 0:
        raise ValueError(f"a numeric baseline must be finite and non-zero, got {baseline}")
    return np.full(array.shape[:-1], float(baseline))


def _divide(values: ArrayLike, divisor: ArrayLike) -> NDArray[np.float64]:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.divide(values, divisor)


def dispersion_across_time_windows(
    returns: ArrayLike,
    r_min: float,
    r_max: float,
    window: int | None = None,
    *,
    eval_points: ArrayLike | None = None,
    baseline: Baseline = None,
) -> NDArray[np.float64]:
    """Chan et al. DT, exactly the reference's ``IqrWithinRuns``: the IQR (``iqr``) of the
    differences R_t - R_{t-1} whose episode t lies in (e - window, e], for each eval point e.

    Eval points are 1-based episodes; by default every e from window + 1 to n (all full windows,
    sliding by one episode). ``window=None`` is one window over the whole run (the reference's
    default). The reference divides the result by the baseline.
    """
    curve = _as_curves(returns, 1, r_min, r_max)
    diffs = np.diff(curve)
    window = len(diffs) if window is None else window
    if window < 1 or (eval_points is None and window > len(diffs)):
        raise ValueError(f"window must be in [1, episodes - 1 = {len(diffs)}], got {window}")
    if eval_points is None:
        dispersions = iqr(np.lib.stride_tricks.sliding_window_view(diffs, window), axis=1)
    else:
        episodes = np.arange(2, len(curve) + 1)  # the episode t of each difference R_t - R_{t-1}
        in_window = [(episodes > e - window) & (episodes <= e) for e in np.atleast_1d(eval_points)]
        if not all(mask.any() for mask in in_window):
            raise ValueError(f"a window of {window} episodes at some eval point holds no difference")
        dispersions = np.array([iqr(diffs[mask]) for mask in in_window])
    return _divide(dispersions, _divisors(curve, baseline))


def dispersion_across_time(
    returns: ArrayLike,
    r_min: float,
    r_max: float,
    window: int | None = 10,
    *,
    eval_points: ArrayLike | None = None,
    baseline: Baseline = None,
) -> float:
    """Chan et al. DT as one number: the mean over windows of ``dispersion_across_time_windows``.

    The reference returns one value per eval point and its analysis takes the median over the eval
    points of a timeframe; we take the mean, because on plateaus (CartPole's runs at 200) many
    windows have IQR 0 and their median would hide the unstable windows. Our default window is 10
    episodes (the reference's class default is the whole run, ``window=None``).
    """
    windows = dispersion_across_time_windows(returns, r_min, r_max, window, eval_points=eval_points, baseline=baseline)
    return float(windows.mean())


def short_term_risk(
    returns: ArrayLike, r_min: float, r_max: float, alpha: float = 0.05, *, baseline: Baseline = None
) -> float:
    """Chan et al. SRT, exactly the reference's ``LowerCVaROnDiffs``: the lower CVaR (``cvar``) of the
    differences R_t - R_{t-1}, of the curve divided by the baseline. Negative; higher is better."""
    curve = _as_curves(returns, 1, r_min, r_max)
    return cvar(np.diff(_divide(curve, _divisors(curve, baseline))), alpha, "lower")


def _drawdowns(curve: NDArray[np.float64]) -> NDArray[np.float64]:
    """The reference's ``compute_drawdown``: the drop below the running maximum, max_{s<=t} R_s - R_t."""
    return np.maximum.accumulate(curve) - curve


def max_drawdown(
    returns: ArrayLike, r_min: float, r_max: float, *, baseline: float | None = None, mean_normalize: bool = False
) -> float:
    """Chan et al.'s maximum drawdown, exactly the reference's ``MaxDrawdown``: max_t (max_{s<=t} R_s - R_t).

    As there, ``baseline`` is subtracted from the curve and ``mean_normalize`` then divides it by the
    absolute value of its mean (the subtraction alone leaves the drawdown unchanged).
    """
    curve = _as_curves(returns, 1, r_min, r_max)
    if baseline is not None:
        curve = curve - baseline
    if mean_normalize:
        curve = _divide(curve, np.abs(curve.mean()))
    return float(_drawdowns(curve).max())


def drawdown_risk(
    returns: ArrayLike,
    r_min: float,
    r_max: float,
    alpha: float = 0.05,
    *,
    tail: Tail = "upper",
    baseline: Baseline = None,
) -> float:
    """Chan et al. LRT, the CVaR of the drawdowns of the curve divided by the baseline (higher is riskier).

    The default, the mean of the largest alpha-fraction of drawdowns, is the reference's
    ``UpperCVaROnDrawdown``; ``tail="lower"`` is its ``LowerCVaROnDrawdown``, which the reference's
    example config lists for LRT. We default to the upper tail because drawdowns are >= 0 and larger
    is worse: the lower tail is 0 whenever alpha of the episodes sit at the running maximum, as on
    every CartPole run that holds 200, so it cannot tell such runs apart.
    """
    curve = _as_curves(returns, 1, r_min, r_max)
    return cvar(_drawdowns(_divide(curve, _divisors(curve, baseline))), alpha, tail)


def dispersion_across_runs(
    curves: ArrayLike, r_min: float, r_max: float, low_pass: float | None = None, *, baseline: Baseline = None
) -> NDArray[np.float64]:
    """Chan et al. DR, exactly the reference's ``IqrAcrossRuns`` at every episode: the IQR across runs
    per episode, after ``lowpass_filter`` if ``low_pass`` is given. As there, the result is divided by
    the baseline, for "curve_range" by the median over runs of ``curve_range``."""
    array = _as_curves(curves, 2, r_min, r_max)
    smoothed = array if low_pass is None else lowpass_filter(array, low_pass)
    divisor = np.median(_divisors(array, baseline))
    return _divide(iqr(smoothed, axis=0), divisor)


def dispersion_across_runs_leave_one_out(curves: ArrayLike, r_min: float, r_max: float) -> NDArray[np.float64]:
    """``dispersion_across_runs(...).mean()`` (no filter, no baseline) of the runs but run k, for each k: the
    jackknife's values from one sort (``iqr_leave_one_out``)."""
    return iqr_leave_one_out(_as_curves(curves, 2, r_min, r_max)).mean(axis=-1)


def _across_runs(
    curves: ArrayLike, r_min: float, r_max: float, low_pass: float | None, baseline: Baseline
) -> NDArray[np.float64]:
    """The reference's ``_CVaR`` preprocessing for 'across': each run divided by its baseline, then filtered."""
    array = _as_curves(curves, 2, r_min, r_max)
    array = _divide(array, _divisors(array, baseline)[:, None])
    return array if low_pass is None else lowpass_filter(array, low_pass)


def cvar_across_runs(
    curves: ArrayLike,
    r_min: float,
    r_max: float,
    alpha: float = 0.05,
    *,
    low_pass: float | None = None,
    tail: Tail = "lower",
    baseline: Baseline = None,
) -> NDArray[np.float64]:
    """The reference's ``LowerCVaROnAcross`` (``tail="upper"``: ``UpperCVaROnAcross``) at every episode:
    the CVaR across runs per episode, of the runs divided by their baseline and then low-pass filtered."""
    array = _across_runs(curves, r_min, r_max, low_pass, baseline)
    return np.array([cvar(episode, alpha, tail) for episode in array.T])


def risk_across_runs(
    curves: ArrayLike,
    r_min: float,
    r_max: float,
    alpha: float = 0.05,
    last: int = 1,
    *,
    low_pass: float | None = None,
    baseline: Baseline = None,
) -> float:
    """Chan et al. RR: the lower CVaR across runs of final performance, each run's mean over its last
    ``last`` episodes (after the baseline and ``low_pass`` of ``cvar_across_runs``). Higher is better.

    With ``last=1`` this is exactly the reference's ``LowerCVaROnAcross`` at the last episode
    (``eval_points=[n]``); averaging the last episodes first is ours, for CartPole's noisy returns.
    """
    array = _across_runs(curves, r_min, r_max, low_pass, baseline)
    if not 1 <= last <= array.shape[1]:
        raise ValueError(f"last must be in [1, episodes], got {last}")
    return cvar(array[:, -last:].mean(axis=1), alpha, "lower")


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
