"""Interval estimates and comparisons of setups (scipy.stats), for per-seed values and for experiment stability."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike
from scipy import stats

from src.analysis.metrics import experiment_stability


def bootstrap_ci(
    values: ArrayLike, statistic: Callable = np.mean, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap CI of ``statistic`` over seeds (scipy.stats.bootstrap, 2,000 resamples)."""
    array = np.asarray(values, dtype=np.float64)
    if array.size < 2:
        raise ValueError(f"a bootstrap CI needs at least 2 values, got {array.size}")
    if np.ptp(array) == 0:
        return float(array[0]), float(array[0])
    result = stats.bootstrap(
        (array,), statistic, confidence_level=confidence, n_resamples=2000, method="percentile", rng=seed
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def jackknife_ci(
    curves: ArrayLike, statistic: Callable[[np.ndarray], float], confidence: float = 0.95
) -> tuple[float, float, float]:
    """Jackknife CI over seeds of a statistic of all runs' curves: (estimate, low, high).

    The leave-one-seed-out values use each seed at most once, so statistics of pairs or of the
    spread across runs are not distorted by duplicates as a resample with replacement would be.
    Standard error sqrt((m - 1) / m * sum (theta_i - mean)^2), Student's t quantile; needs 3 seeds.
    """
    array = np.asarray(curves, dtype=np.float64)
    m = len(array)
    if m < 3:
        raise ValueError(f"a jackknife CI needs at least 3 seeds, got {m}")
    estimate = float(statistic(array))
    leave_one_out = np.array([statistic(np.delete(array, k, axis=0)) for k in range(m)])
    se = np.sqrt((m - 1) / m * ((leave_one_out - leave_one_out.mean()) ** 2).sum())
    half = stats.t.ppf(0.5 + confidence / 2, m - 1) * se
    return estimate, estimate - half, estimate + half


def experiment_stability_ci(curves: ArrayLike, r_min: float, r_max: float, confidence: float = 0.95):
    """Jackknife CI of experiment stability (eqs. 7-9) over seeds: (estimate, low, high).

    Resampling seeds with replacement would pair a seed with its own copy at distance 0 and
    inflate the statistic; the jackknife only ever pairs distinct seeds.
    """
    return jackknife_ci(curves, lambda c: experiment_stability(c, r_min, r_max), confidence)


def probability_of_improvement(a: ArrayLike, b: ArrayLike) -> float:
    """P(X > Y) + P(X = Y) / 2 for X from a, Y from b (Agarwal et al. 2021): Mann-Whitney U / (n m)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return float(stats.mannwhitneyu(x, y).statistic / (len(x) * len(y)))


def hedges_g(a: ArrayLike, b: ArrayLike) -> float:
    """Standardised mean difference with the small-sample correction J = 1 - 3 / (4 (n + m) - 9)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n, m = len(x), len(y)
    if n < 2 or m < 2:
        return float("nan")
    pooled = np.sqrt(((n - 1) * x.var(ddof=1) + (m - 1) * y.var(ddof=1)) / (n + m - 2))
    if pooled == 0:
        return 0.0 if x.mean() == y.mean() else float(np.sign(x.mean() - y.mean()) * np.inf)
    return float((x.mean() - y.mean()) / pooled * (1 - 3 / (4 * (n + m) - 9)))


def holm(p_values: ArrayLike, family: int | None = None) -> np.ndarray:
    """Holm's step-down adjustment along the last axis: p_(i) * (m - i + 1), made monotone, capped at 1, where m
    is the k p-values' number, or ``family`` when they are a (possibly data-chosen) subset of a family of that
    many hypotheses: at the first true null rejected, all earlier rejections are false nulls, so m - i + 1 is at
    least the family's number of true nulls and the family-wise error stays at most alpha (Bonferroni over them)."""
    p = np.asarray(p_values, dtype=np.float64)
    k = p.shape[-1]
    if family is not None and family < k:
        raise ValueError(f"a family of {family} hypotheses cannot hold {k} p-values")
    order = np.argsort(p, axis=-1)
    ranked = np.take_along_axis(p, order, axis=-1) * ((family or k) - np.arange(k))
    adjusted = np.minimum(np.maximum.accumulate(ranked, axis=-1), 1.0)
    out = np.empty_like(p)
    np.put_along_axis(out, order, adjusted, axis=-1)
    return out


@dataclass(frozen=True)
class Comparison:
    name: str
    mean_a: float
    mean_b: float
    p_value: float  # Welch's t-test, two-sided
    p_holm: float
    hedges_g: float
    probability_of_improvement: float
    p_paired: float = float("nan")  # paired t-test over the keys both samples have (e.g. the seed), two-sided
    p_paired_holm: float = float("nan")
    p_wilcoxon: float = float("nan")  # Wilcoxon signed-rank test over the same pairs
    n_pairs: int = 0


def paired_tests(a: pd.Series, b: pd.Series) -> tuple[float, float, int]:
    """(paired t-test p, Wilcoxon signed-rank p, pairs) over the index keys both samples have. A seed shares its
    initial weights, exploration, sampling and start states across setups (common random numbers), so two
    setups' runs of one seed are a pair. Identical pairs (every difference 0): p = 1."""
    x, y = a.align(b, join="inner")
    if len(x) < 2:
        return float("nan"), float("nan"), len(x)
    differences = (x - y).to_numpy(dtype=np.float64)
    if not differences.any():
        return 1.0, 1.0, len(x)
    t = float(stats.ttest_rel(x, y).pvalue)
    return (1.0 if np.isnan(t) else t), float(stats.wilcoxon(x, y).pvalue), len(x)


def compare(pairs: Sequence[tuple[str, ArrayLike, ArrayLike]]) -> list[Comparison]:
    """Welch's t-test for each (name, a, b), Holm-corrected over the family, with effect size and P(a > b). Where
    a and b are pandas Series keyed by what pairs them (the seed), also the paired t-test (Holm-corrected) and
    Wilcoxon's signed-rank test."""
    p = [
        float(stats.ttest_ind(a, b, equal_var=False).pvalue) if min(len(a), len(b)) >= 2 else np.nan
        for _, a, b in pairs
    ]
    p = [1.0 if np.isnan(v) else v for v in p]  # identical constant samples: no evidence of a difference
    nan = (float("nan"), float("nan"), 0)
    paired = [paired_tests(a, b) if isinstance(a, pd.Series) and isinstance(b, pd.Series) else nan for _, a, b in pairs]
    paired_p = np.array([t for t, _, _ in paired])
    paired_holm = np.full(len(pairs), np.nan)
    testable = ~np.isnan(paired_p)
    if testable.any():
        paired_holm[testable] = holm(paired_p[testable])
    return [
        Comparison(
            name,
            float(np.mean(a)),
            float(np.mean(b)),
            p_i,
            float(q),
            hedges_g(a, b),
            probability_of_improvement(a, b),
            t,
            float(t_holm),
            w,
            n,
        )
        for (name, a, b), p_i, q, (t, w, n), t_holm in zip(pairs, p, holm(p), paired, paired_holm, strict=True)
    ]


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
