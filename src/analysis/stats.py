"""Interval estimates and comparisons of setups (scipy.stats), for per-seed values and for experiment stability."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats

from src.analysis.metrics import experiment_stability, experiment_stability_leave_one_out


def t_interval(values: ArrayLike, confidence: float = 0.95) -> tuple[float, float]:
    """Student's t interval of the mean over seeds (scipy.stats.ttest_1samp). It covers at its level from 2
    normal seeds on, where the percentile bootstrap covers 74 % at 3 seeds and 91 % at 10 (its resamples are
    narrower than the seeds' spread by sqrt((m - 1) / m) and cannot reach beyond the observed values)."""
    array = np.asarray(values, dtype=np.float64)
    if array.size < 2:
        raise ValueError(f"a t interval needs at least 2 values, got {array.size}")
    if np.ptp(array) == 0:
        return float(array[0]), float(array[0])
    interval = stats.ttest_1samp(array, 0.0).confidence_interval(confidence)
    return float(interval.low), float(interval.high)


def jackknife_ci(
    curves: ArrayLike, statistic: Callable[[np.ndarray], float], confidence: float = 0.95
) -> tuple[float, float, float]:
    """Jackknife CI over seeds of a statistic of all runs' curves: (estimate, low, high).

    The leave-one-seed-out values use each seed at most once, so statistics of pairs or of the
    spread across runs are not distorted by duplicates as a resample with replacement would be.
    Needs 3 seeds.
    """
    array = np.asarray(curves, dtype=np.float64)
    if len(array) < 3:
        raise ValueError(f"a jackknife CI needs at least 3 seeds, got {len(array)}")
    leave_one_out = np.array([statistic(np.delete(array, k, axis=0)) for k in range(len(array))])
    return jackknife_interval(float(statistic(array)), leave_one_out, confidence)


def jackknife_interval(
    estimate: float, leave_one_out: ArrayLike, confidence: float = 0.95
) -> tuple[float, float, float]:
    """(estimate, low, high) from the m leave-one-seed-out values: standard error
    sqrt((m - 1) / m * sum (theta_i - mean)^2), Student's t quantile with m - 1 degrees of freedom."""
    theta = np.asarray(leave_one_out, dtype=np.float64)
    m = len(theta)
    se = np.sqrt((m - 1) / m * ((theta - theta.mean()) ** 2).sum())
    half = stats.t.ppf(0.5 + confidence / 2, m - 1) * se
    return estimate, estimate - half, estimate + half


def experiment_stability_ci(curves: ArrayLike, r_min: float, r_max: float, confidence: float = 0.95):
    """Jackknife CI of experiment stability (eqs. 7-9) over seeds: (estimate, low, high).

    Resampling seeds with replacement would pair a seed with its own copy at distance 0 and
    inflate the statistic; the jackknife only ever pairs distinct seeds. Its leave-one-out values come from one
    pass over the pairs (``metrics.experiment_stability_leave_one_out``).
    """
    if len(curves) < 3:
        raise ValueError(f"a jackknife CI needs at least 3 seeds, got {len(curves)}")
    leave_one_out = experiment_stability_leave_one_out(curves, r_min, r_max)
    return jackknife_interval(experiment_stability(curves, r_min, r_max), leave_one_out, confidence)


def benjamini_yekutieli(p_values: ArrayLike, q: float) -> tuple[np.ndarray, np.ndarray]:
    """The Benjamini-Yekutieli step-up along the last axis (2001, Theorem 1.3; scipy.stats.false_discovery_control
    with method="by"), NaN p-values left out of the family: (adjusted p, the level of the matching intervals).

    It keeps the false discovery rate at q under any dependence between the tests, as a sweep's tests share its
    seeds. The level is the false-coverage-statement rate's (Benjamini and Yekutieli 2005): with R of the family's
    M tests rejected, an interval at 1 - max(R, 1) q / (M c(M)), c(M) = 1 + 1/2 + ... + 1/M, excludes 0 exactly
    where its test rejects (step-up: each rejected p is at most R q / (M c(M)), each other one above it)."""
    p = np.asarray(p_values, dtype=np.float64)
    tested = ~np.isnan(p)
    family = tested.sum(-1, keepdims=True)
    c = np.cumsum(1.0 / np.arange(1, p.shape[-1] + 1))
    scale = family * np.take(c, np.maximum(family, 1) - 1)  # M c(M)
    order = np.argsort(np.where(tested, p, np.inf), axis=-1)
    ranked = np.take_along_axis(np.where(tested, p, np.inf), order, axis=-1)
    rank = np.arange(1, p.shape[-1] + 1)
    with np.errstate(invalid="ignore"):  # a draw with no test at all: inf * 0
        stepped = np.minimum.accumulate((ranked * scale / rank)[..., ::-1], axis=-1)[..., ::-1]
    adjusted = np.empty_like(p)
    np.put_along_axis(adjusted, order, np.minimum(stepped, 1.0), axis=-1)
    rejected = (np.where(tested, adjusted, np.inf) < q).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        level = np.maximum(rejected, 1) * q / scale[..., 0]
    return np.where(tested, adjusted, np.nan), level


def variance_explained(values: ArrayLike, groups: ArrayLike) -> tuple[float, float]:
    """(eta squared, one-way ANOVA p-value) of ``values`` grouped by one factor (scipy.stats.f_oneway)."""
    y, g = np.asarray(values, dtype=np.float64), np.asarray(groups)
    levels = [y[g == level] for level in np.unique(g)]
    between = sum(len(v) * (v.mean() - y.mean()) ** 2 for v in levels)
    total = ((y - y.mean()) ** 2).sum()
    total = 0.0 if total <= 1e-12 * (y**2).sum() else total  # only rounding: every value the same
    testable = len(levels) > 1 and any(len(v) > 1 for v in levels) and total > 0
    p = float(stats.f_oneway(*levels).pvalue) if testable else float("nan")
    return (float(between / total) if total > 0 else 0.0), p


def t_test_power(n: np.ndarray, seed_sd: float, margin: float, alpha: float) -> np.ndarray:
    """The power of a two-sided t-test over n seeds at ``alpha`` against a true difference of ``margin``, one seed's
    difference of standard deviation ``seed_sd``: the noncentral t on n - 1 degrees of freedom (as statsmodels'
    ``TTestPower``)."""
    n = np.asarray(n, dtype=np.float64)
    critical = stats.t.ppf(1 - alpha / 2, n - 1)
    shift = margin * np.sqrt(n) / seed_sd
    with np.errstate(all="ignore"):  # scipy's noncentral t gives NaN far in its tails: the normal's there
        upper = stats.nct.sf(critical, n - 1, shift)
        lower = stats.nct.cdf(-critical, n - 1, shift)
    upper = np.where(np.isnan(upper), stats.norm.sf(critical - shift), upper)
    return upper + np.where(np.isnan(lower), stats.norm.cdf(-critical - shift), lower)


def seeds_to_detect(seed_sd: float, margin: float, alpha: float, power: float, most: int = 10_000) -> int | None:
    """The fewest seeds from which a two-sided t-test over seeds at ``alpha`` finds a true difference of ``margin``
    with probability ``power`` (``t_test_power``, increasing in n: found by bisection). None beyond ``most`` seeds
    or where the spread is unknown."""
    if not (np.isfinite(seed_sd) and np.isfinite(margin) and seed_sd > 0 and margin > 0):
        return None
    low, high = 2, most  # power(low - 1) < power <= power(high), once high qualifies
    if t_test_power(high, seed_sd, margin, alpha) < power:
        return None
    while low < high:
        middle = (low + high) // 2
        if t_test_power(middle, seed_sd, margin, alpha) >= power:
            high = middle
        else:
            low = middle + 1
    return low
