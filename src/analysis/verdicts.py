"""Every verdict the report makes, as a pure function of a panel and a draw of its seeds.

A verdict function takes a ``Panel`` and counts (B, m), how often each seed is drawn, and returns one
``Verdict`` per question with B outcomes. The observed sweep is the draw of all ones; the replication
probability, the seeds needed and the sequential looks (``src.analysis.replication``) call the same
function on other draws, so every verdict here gets all three.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from src.analysis.panel import (
    Panel,
    _t_p,
    eta_squared,
    eta_squared_runs,
    jackknife_se,
    leave_one_out_sums,
    moments,
    omega_squared,
    paired_t,
    repeated_measures_anova,
    run_sums,
    seed_means,
    standard_error_scale,
    welch,
)
from src.analysis.stats import benjamini_yekutieli

ALPHA = 0.05
PRIMARY_ALPHA = ALPHA / 2  # the paper's two claims share ALPHA (Bonferroni), each part tested at it
CAPACITY, BATCH = "replay.capacity", "agent.batch_size"
CLAIM_1 = "claim 1: minibatch size matters more than replay buffer size"
CLAIM_2 = "claim 2: minibatch 10 is the most stable"
NO_EVIDENCE = "no evidence"  # a test that did not reject: no verdict, so it has no replication probability
EQUIVALENT = "equivalent"  # no difference larger than the metric's margin: the CI lies inside (-margin, margin)
# The margin of each metric, in its units: the smallest difference worth finding. s_conv and s_exp lie in [0, 1]
# (0.95-0.99 on the paper's grid) and claim 2 rests on differences of 0.02-0.03; stable gain and the normalised
# AUC lie in [0, 1] and spread over it. Returns, in each env's own units, have none.
# Claim 1's omega^2 difference (a share of variance, in [-1, 1]) has 0.05: five points of variance explained.
MARGINS = {
    "convergence_stability": 0.01,
    "experiment_stability": 0.01,
    "stable_gain": 0.05,
    "normalized_auc": 0.05,
    "omega_squared": 0.05,
}


@dataclass(frozen=True)
class Verdict:
    """One question's answer on B draws of seeds."""

    key: str  # the question, the same on every draw
    outcome: np.ndarray  # (B,) labels, e.g. "supported" / "not supported", "10 more stable" / "no difference"
    estimate: np.ndarray  # (B,) the effect the outcome rests on (a mean difference, or an omega^2 difference)
    low: np.ndarray  # (B,) its CI at the level of its test, so that it excludes 0 where the test rejects (NaN: none)
    high: np.ndarray
    p: np.ndarray  # (B,) the p-value the outcome uses (adjusted for its family)
    rule: str  # the decision rule, in words
    descriptive: bool = False  # an estimate (a level's rank), not a decision: it has no replication probability
    margin: float = float("nan")  # a comparison's equivalence margin (NaN: none)
    seed_sd: np.ndarray | None = None  # (B,) a comparison's standard error times the root of its seeds
    alpha: float = float("nan")  # the level of the comparison's test and CI on the sweep
    se: np.ndarray | None = None  # (B,) a claim part's standard error, and its t-test's degrees of freedom: what
    df: np.ndarray | None = None  # the sequential looks (src.analysis.sequential) bound the effect with


VerdictFunction = Callable[[Panel, np.ndarray], list[Verdict]]


def _direction(estimate: np.ndarray, decided: np.ndarray, more: str, less: str) -> np.ndarray:
    """``more`` where decided and the estimate is positive, ``less`` where negative, else ``NO_EVIDENCE``."""
    return np.where(decided & (estimate > 0), more, np.where(decided & (estimate < 0), less, NO_EVIDENCE))


def _comparison(
    estimate: np.ndarray, low: np.ndarray, high: np.ndarray, decided: np.ndarray, margin: float, more: str, less: str
) -> np.ndarray:
    """A comparison's outcome: ``more`` or ``less`` where decided; else ``EQUIVALENT`` where its CI lies inside
    (-margin, margin), the two one-sided tests at the CI's level (Schuirmann 1987); else ``NO_EVIDENCE``."""
    with np.errstate(invalid="ignore"):
        equivalent = ~decided & (low > -margin) & (high < margin)
    return np.where(equivalent, EQUIVALENT, _direction(estimate, decided, more, less))


def _interval(
    mean: np.ndarray, se: np.ndarray, df: np.ndarray | float, alpha: np.ndarray | float = ALPHA
) -> tuple[np.ndarray, np.ndarray]:
    """The two-sided 1 - alpha t interval of a mean with standard error ``se`` on ``df`` degrees of freedom (at
    least 1): it excludes 0 exactly where the t-test's p is below alpha."""
    with np.errstate(invalid="ignore"):
        half = stats.t.ppf(1 - np.asarray(alpha) / 2, np.maximum(np.asarray(df), 1)) * se
    half = np.where(se == 0, 0.0, half)
    return mean - half, mean + half


def _df(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """A t-test's degrees of freedom over the weighted units: their weight less 1, as the tests' p uses."""
    return np.where(np.isnan(x), 0.0, w).sum(-1) - 1


def _levels(panel: Panel, factor: str) -> np.ndarray:
    return panel.setups[factor].astype(float).to_numpy()


def _jackknife_test(
    estimate: np.ndarray, leave_one_out: np.ndarray, counts: np.ndarray, alpha: float
) -> tuple[np.ndarray, ...]:
    """(low, high, p, se, n) of a statistic of all seeds from its delete-one-seed values: t on n - 1 df, n the seeds
    drawn, as the paired t-tests count them (a replicate of a new sweep's n seeds is n seeds, whatever its ties);
    NaN below 3 distinct seeds."""
    se, distinct = jackknife_se(leave_one_out, counts)
    n = counts.sum(1)
    se = np.where(distinct >= 3, se, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(distinct >= 3, _t_p(estimate / se, n - 1, estimate, se), np.nan)
    low, high = _interval(estimate, se, n - 1, alpha)
    return low, high, p, se, n


def omega_difference(panel: Panel, counts: np.ndarray, s_exp: np.ndarray | None = None) -> dict[str, tuple]:
    """Claim 1's two parts: part -> (omega^2 minibatch - omega^2 capacity on each draw (B,), and with one copy of
    each seed left out (B, m)). s_conv per run, and s_exp per setup (eqs. 7-9 over the setup's seeds)."""
    batch, capacity = _levels(panel, BATCH), _levels(panel, CAPACITY)
    s_conv = panel.values["convergence_stability"]
    s_exp = panel.experiment_stability(counts) if s_exp is None else s_exp
    s_exp_out = panel.experiment_stability_leave_one_out(counts)

    def setup_sums(x: np.ndarray) -> tuple:  # one value per setup, weight 1
        present = ~np.isnan(x)
        x0 = np.where(present, x, 0.0)
        return present.astype(np.float64), x0, x0**2

    found = {}
    for part, sums, out in [
        ("s_conv per run", run_sums(s_conv, counts), leave_one_out_sums(s_conv, counts)),
        ("s_exp per setup", setup_sums(s_exp), setup_sums(s_exp_out)),
    ]:
        difference = omega_squared(*sums, batch) - omega_squared(*sums, capacity)
        left_out = omega_squared(*out, batch) - omega_squared(*out, capacity)
        found[part] = (difference, np.where(counts > 0, left_out, np.nan))
    return found


def claim_1(
    panel: Panel, counts: np.ndarray, s_exp: np.ndarray | None = None, margins: dict[str, float] = MARGINS
) -> list[Verdict]:
    """The paper's claim 1: minibatch size explains more variance than capacity, for convergence stability per run
    and experiment stability per setup. Each part: omega^2 (adjusted for the levels: 4 minibatch sizes against 19
    capacities) of minibatch minus capacity, with its delete-one-seed jackknife CI at 1 - PRIMARY_ALPHA; "yes"
    where the CI lies above 0, equivalent where it lies within the ``omega_squared`` margin. The claim holds where
    both parts do (an intersection-union test, Berger 1982: each part at the claim's level). ``s_exp``: the draws'
    experiment stability (B, S), where the caller has it."""
    if not {CAPACITY, BATCH} <= set(panel.setups) or min(panel.setups[[CAPACITY, BATCH]].nunique()) < 2:
        return []
    B = len(counts)
    margin = margins.get("omega_squared", np.nan)
    parts = []
    for name, (difference, left_out) in omega_difference(panel, counts, s_exp).items():
        low, high, p, se, n = _jackknife_test(difference, left_out, counts, PRIMARY_ALPHA)
        parts.append(
            Verdict(
                f"claim 1, {name}: minibatch explains more variance than capacity",
                _comparison(difference, low, high, p < PRIMARY_ALPHA, margin, "yes", "no"),
                difference,
                low,
                high,
                p,
                f"omega^2 minibatch - omega^2 capacity > 0: its seed jackknife CI at {1 - PRIMARY_ALPHA:.1%} above 0; "
                f"equivalent where it lies within ±{margin:g}",
                margin=margin,
                seed_sd=se * np.sqrt(n),
                alpha=PRIMARY_ALPHA,
                se=se,
                df=n - 1,
            )
        )
    overall = Verdict(
        CLAIM_1,
        _claim(parts, "yes"),
        np.minimum(*(v.estimate for v in parts)),
        np.full(B, np.nan),
        np.full(B, np.nan),
        np.maximum(*(v.p for v in parts)),
        f"both parts hold (intersection-union: the larger p below {PRIMARY_ALPHA:g}); not supported where a part "
        "is decided against",
    )
    return [overall, *parts]


def _claim(parts: list[Verdict], holds: str) -> np.ndarray:
    """A claim of ``parts`` (an intersection-union test): supported where every part's outcome is ``holds``, not
    supported where a part is decided otherwise (against it, or equivalent), else no evidence."""
    supported = np.logical_and.reduce([v.outcome == holds for v in parts])
    against = np.logical_or.reduce([(v.outcome != holds) & (v.outcome != NO_EVIDENCE) for v in parts])
    return np.where(supported, "supported", np.where(against, "not supported", NO_EVIDENCE))


def claim_2(
    panel: Panel, counts: np.ndarray, s_exp: np.ndarray | None = None, margins: dict[str, float] = MARGINS
) -> list[Verdict]:
    """The paper's claim 2: minibatch 10 is the most stable. s_conv of minibatch 10 against each other minibatch
    (at capacity 500, else over the capacities both have), and s_exp (eqs. 7-9, as each seed's share) over the
    capacities both have. Each comparison takes the seed as its unit: each seed's mean difference over the
    matched setups, a paired t-test over the seeds (for s_exp with the jackknife's standard error), and a CI at
    1 - PRIMARY_ALPHA; equivalent where that CI lies within the metric's margin. Supported where 10 beats every
    other minibatch on both metrics (intersection-union: each comparison at the claim's level). ``s_exp`` is
    unused (the shares carry it), kept for ``paper_claims``."""
    del s_exp
    if not {CAPACITY, BATCH} <= set(panel.setups):
        return []
    batch, capacity = _levels(panel, BATCH), _levels(panel, CAPACITY)
    at_500 = capacity == 500
    unit = at_500 if len(np.unique(batch[at_500])) >= 2 else np.ones_like(at_500)
    where = "at capacity 500" if unit is at_500 else "pooled over capacities"
    others = sorted(b for b in np.unique(batch[unit]) if b != 10)
    if 10 not in set(batch[unit]) or not others:
        return []
    B = len(counts)
    metrics = [("s_conv", unit, f"{where}, per seed", "convergence_stability")]
    if len(np.unique(capacity)) >= 2:
        metrics.append(("s_exp", np.ones_like(unit), "per capacity", "experiment_stability"))
    verdicts = []
    for label, rows, place, metric in metrics:
        values, u = _run_values(panel, counts, metric)
        for b in others:
            caps = sorted(set(capacity[rows & (batch == 10)]) & set(capacity[rows & (batch == b)]))
            ia = [np.flatnonzero(rows & (batch == 10) & (capacity == c))[0] for c in caps]
            ib = [np.flatnonzero(rows & (batch == b) & (capacity == c))[0] for c in caps]
            x = seed_means(values[:, ia] - values[:, ib], np.arange(len(caps)))
            mean, se, p = paired_t(x, np.zeros_like(x), counts, u)
            df = _df(x, counts)
            low, high = _interval(mean, se, df, PRIMARY_ALPHA)
            margin = margins.get(metric, np.nan)
            verdicts.append(
                Verdict(
                    f"claim 2: {label}, minibatch 10 vs {int(b)} ({place})",
                    _comparison(mean, low, high, p < PRIMARY_ALPHA, margin, "10 more stable", "10 less stable"),
                    mean,
                    low,
                    high,
                    p,
                    f"paired t-test over seeds, p < {PRIMARY_ALPHA:g}"
                    + (" (jackknife standard error of eqs. 7-9)" if u else "")
                    + f"; equivalent where the CI lies within ±{margin:g}",
                    margin=margin,
                    seed_sd=se * np.sqrt(df + 1),
                    alpha=PRIMARY_ALPHA,
                    se=se,
                    df=df,
                )
            )
    nan = np.full(B, np.nan)
    overall = Verdict(
        CLAIM_2,
        _claim(verdicts, "10 more stable"),
        np.min(np.stack([v.estimate for v in verdicts]), axis=0),
        nan,
        nan,
        np.max(np.stack([v.p for v in verdicts]), axis=0),
        f"minibatch 10 beats every other minibatch on both metrics (intersection-union: the largest p below "
        f"{PRIMARY_ALPHA:g}); not supported where a comparison is decided against it or equivalent",
    )
    return [overall, *verdicts]


def paper_claims(panel: Panel, counts: np.ndarray, margins: dict[str, float] = MARGINS) -> list[Verdict]:
    """The paper's two claims, where the sweep has the paper's axes: the primary verdicts, sharing ALPHA."""
    s_exp = panel.experiment_stability(counts)
    return [*claim_1(panel, counts, s_exp, margins), *claim_2(panel, counts, s_exp, margins)]


STABILITY = {"convergence_stability": "s_conv", "experiment_stability": "s_exp", "stable_gain": "stable gain"}
FACTOR_PREFIX = "factor "  # every key of factor_comparisons starts with it


def rank_key(factor: str, level: str, label: str) -> str:
    return f"{FACTOR_PREFIX}{factor}={level}: rank by {label}"


def comparison_key(factor: str, level: str, best: str, label: str) -> str:
    return f"{FACTOR_PREFIX}{factor}={level} vs {best} (the most stable), {label}"


def eta_key(factor: str, label: str) -> str:
    return f"{FACTOR_PREFIX}{factor}: variance of {label} explained (eta^2)"


def divergence_key(factor: str) -> str:
    return f"{FACTOR_PREFIX}{factor}: divergence rate differs between levels"


def most_key(label: str) -> str:
    return f"{FACTOR_PREFIX}explaining most variance of {label}"


MAX_LEVELS = 20  # a factor with more levels is a continuous param (each of a study's trials has its own value)


def compared_factors(panel: Panel) -> list[str]:
    """The params in which the panel's setups differ, in at most ``MAX_LEVELS`` levels: a level per trial of an
    Optuna study holds one setup, and ranking hundreds of them by noise would cost minutes and say nothing."""
    return [
        c for c in panel.setups.columns if c != "setup" and 2 <= panel.setups[c].astype(str).nunique() <= MAX_LEVELS
    ]


def ordered_levels(values: pd.Series) -> list[str]:
    """A factor's levels as strings, in numeric order where they are all numbers, else in text order."""
    levels = list(values.astype(str).unique())
    try:
        return sorted(levels, key=float)
    except ValueError:
        return sorted(levels)


def _run_values(panel: Panel, counts: np.ndarray, metric: str) -> tuple[np.ndarray, bool]:
    """(B, S, m) per-run values of a stability metric on each draw, and whether they are shares of a U-statistic:
    s_exp per run is its share of eqs. 7-9 (``Panel.run_experiment_stability``)."""
    if metric == "experiment_stability":
        return panel.run_experiment_stability(counts), True
    values = panel.values[metric]
    return np.broadcast_to(values, (len(counts), *values.shape)), False


def _level_means(values: np.ndarray, counts: np.ndarray, rows: dict[str, np.ndarray], u: bool) -> dict:
    """level -> (mean, 95 % CI low, high) on each draw: the t interval over the seeds' means at the level (the
    jackknife's for s_exp's shares). Descriptive: the intervals are marginal, one per level."""
    found = {}
    for level, index in rows.items():
        x = seed_means(values, index)
        n, mean, var = moments(x, counts)
        with np.errstate(invalid="ignore", divide="ignore"):
            se = standard_error_scale(n, u) * np.sqrt(var / n)
        found[level] = (mean, *_interval(mean, se, n - 1))
    return found


@dataclass(frozen=True)
class _Test:
    """One t-test on B draws: (difference, its standard error, degrees of freedom, two-sided p) and how."""

    how: str
    mean: np.ndarray
    se: np.ndarray
    df: np.ndarray
    p: np.ndarray
    n: np.ndarray  # the seeds (of each level, for Welch): the standard error is a seed's spread over its root


def _against(counts: np.ndarray, values: tuple[np.ndarray, bool], grouping: tuple, pair: tuple, rows: dict) -> _Test:
    """Level ``pair[0]`` minus level ``pair[1]`` on one metric (``values``: its per-run values on the draws, and
    whether they are s_exp's shares), with the seed as the unit: each seed's mean difference over the setups that
    differ only in this factor (paired t-test over the seeds), or where fewer than 2 seeds have such a difference,
    each seed's mean at each level (paired by seed where both levels have at least 2 seeds in common, Welch's
    t-test otherwise). For shares,
    the jackknife's standard error (``u_statistic_scale``)."""
    (drawn, u), (level, best) = values, pair
    ia, ib = _pairs(grouping, level, best)
    x = seed_means(drawn[:, ia] - drawn[:, ib], np.arange(len(ia))) if ia else np.full(counts.shape, np.nan)
    if np.count_nonzero(~np.isnan(x[0])) >= 2:  # which seeds have a value is the same on every draw
        mean, se, p = paired_t(x, np.zeros_like(x), counts, u)
        df = _df(x, counts)
        return _Test("paired", mean, se, df, p, df + 1)
    x, y = seed_means(drawn, rows[level]), seed_means(drawn, rows[best])
    if np.count_nonzero(~np.isnan(x[0] - y[0])) >= 2:
        mean, se, p = paired_t(x, y, counts, u)
        df = _df(x - y, counts)
        return _Test("paired", mean, se, df, p, df + 1)
    mean, se, df, p = welch(x, y, counts, counts, u)
    return _Test("Welch", mean, se, df, p, np.minimum(moments(x, counts)[0], moments(y, counts)[0]))


def _factor_test(values: np.ndarray, counts: np.ndarray, rows: dict[str, np.ndarray], u: bool) -> np.ndarray:
    """p of "the factor matters" with the seed as the unit: the repeated-measures ANOVA of the seeds' means per
    level (Greenhouse-Geisser), or for levels that share no seeds a one-way ANOVA of the seeds' means."""
    means = np.stack([seed_means(values, index) for index in rows.values()], axis=-1)  # (B, m, k)
    if np.count_nonzero(~np.isnan(means[0]).any(-1)) >= 2:
        return repeated_measures_anova(means, counts, u)[1]
    k = means.shape[-1]
    flat = np.moveaxis(means, -1, 1).reshape(len(counts), -1)
    return eta_squared(flat, np.tile(counts, k), np.repeat(np.arange(k), counts.shape[1]), u)[1]


def factor_comparisons(panel: Panel, counts: np.ndarray, margins: dict[str, float] = MARGINS) -> list[Verdict]:
    """For every param the sweep varies (in at most ``MAX_LEVELS`` levels) and each stability metric (s_conv,
    s_exp as each run's share of eqs. 7-9, stable gain): its levels ranked by their mean (descriptive, with 95 % t
    CIs over the seeds' means); each level against the most stable one (chosen on the observed sweep, so the keys
    are the same on every draw); eta^2 of the factor, tested by the repeated-measures ANOVA of the seeds' means;
    where runs diverged, whether the factor's levels diverge at different rates; and, where several factors vary,
    which explains most variance (descriptive). Exploratory: the family is every
    pair of every factor's levels on every metric (the most stable level is chosen on the data, so its
    comparisons are a subset of the pairs) and every ANOVA, under the Benjamini-Yekutieli false discovery rate
    ALPHA; each comparison's interval is at the matching false-coverage level (``stats.benjamini_yekutieli``)."""
    factors = compared_factors(panel)
    groupings = {factor: _grouping(panel, factor) for factor in factors}
    B = len(counts)
    nan = np.full(B, np.nan)
    found: list[Verdict] = []
    tested: list[tuple] = []  # (kind, payload, p (B,)): the exploratory family, in order
    for metric, label in STABILITY.items():
        values, u = _run_values(panel, counts, metric)
        seen, _ = _run_values(panel, panel.observed(), metric)
        etas = []
        for factor in factors:
            level_of = panel.setups[factor].astype(str).to_numpy()
            rows = {level: np.flatnonzero(level_of == level) for level in ordered_levels(panel.setups[factor])}
            means = _level_means(values, counts, rows, u)
            observed = {level: float(v[0][0]) for level, v in _level_means(seen, panel.observed(), rows, u).items()}
            best = max(observed, key=lambda level: -np.inf if np.isnan(observed[level]) else observed[level])
            stacked = np.stack([np.nan_to_num(means[level][0], nan=-np.inf) for level in rows], axis=-1)
            ranks = (-stacked).argsort(axis=-1, kind="stable").argsort(axis=-1) + 1
            for k, level in enumerate(rows):
                mean, low, high = means[level]
                found.append(
                    Verdict(
                        rank_key(factor, level, label),
                        np.char.add("rank ", ranks[:, k].astype(str)),
                        mean,
                        low,
                        high,
                        nan,
                        "rank of the level's mean over its seeds (1: most stable); 95 % t CI",
                        descriptive=True,
                    )
                )
            levels = list(rows)
            for i, a in enumerate(levels):
                for b in levels[i + 1 :]:
                    pair = (b, a) if a == best else (a, b)  # a shown comparison is the level minus the best
                    test = _against(counts, (values, u), groupings[factor], pair, rows)
                    shown = best in pair
                    payload = (factor, label, pair[0], best, test, margins.get(metric, np.nan))
                    tested.append(("pair", payload if shown else None, test.p))
            if u:
                eta, _ = _share_eta(values, counts, level_of)
            else:
                eta, _ = eta_squared_runs(panel.values[metric], counts, level_of)
            etas.append(eta)
            tested.append(("eta", (factor, label, eta), _factor_test(values, counts, rows, u)))
        if len(factors) >= 2:
            stacked = np.stack(etas, axis=-1)
            found.append(
                Verdict(
                    most_key(label),
                    np.asarray(factors)[np.argmax(stacked, axis=-1)],
                    stacked.max(axis=-1),
                    nan,
                    nan,
                    nan,
                    "the largest eta^2",
                    descriptive=True,
                )
            )
    if panel.diverged is not None and panel.diverged.any():
        failed = np.broadcast_to(panel.diverged.astype(np.float64), (B, *panel.diverged.shape))
        for factor in factors:
            level_of = panel.setups[factor].astype(str).to_numpy()
            rows = {level: np.flatnonzero(level_of == level) for level in ordered_levels(panel.setups[factor])}
            rates = np.stack([moments(seed_means(failed, index), counts)[1] for index in rows.values()], axis=-1)
            spread = rates.max(-1) - rates.min(-1)
            tested.append(("divergence", (factor, spread), _factor_test(failed, counts, rows, False)))
    if not tested:
        return found
    adjusted, level = benjamini_yekutieli(np.stack([p for *_, p in tested], axis=-1), ALPHA)
    for k, (kind, payload, _) in enumerate(tested):
        if payload is None:
            continue
        decided = adjusted[:, k] < ALPHA
        if kind == "pair":
            factor, label, other, best, test, margin = payload
            low, high = _interval(test.mean, test.se, test.df, level)
            found.append(
                Verdict(
                    comparison_key(factor, other, best, label),
                    _comparison(test.mean, low, high, decided, margin, "more stable", "less stable"),
                    test.mean,
                    low,
                    high,
                    adjusted[:, k],
                    f"{test.how} t-test over seeds, Benjamini-Yekutieli over the exploratory family, q < {ALPHA:g}; "
                    f"CI at the matching false-coverage level; equivalent where it lies within ±{margin:g}",
                    margin=margin,
                    seed_sd=test.se * np.sqrt(test.n),
                    alpha=float(np.asarray(level).reshape(-1)[0]),
                )
            )
        elif kind == "divergence":
            factor, spread = payload
            found.append(
                Verdict(
                    divergence_key(factor),
                    np.where(decided, "differs", NO_EVIDENCE),
                    spread,
                    nan,
                    nan,
                    adjusted[:, k],
                    "repeated-measures ANOVA of each seed's share of diverged runs per level, Benjamini-Yekutieli "
                    f"over the exploratory family, q < {ALPHA:g}; estimate: the highest level's rate less the lowest's",
                )
            )
        else:
            factor, label, eta = payload
            found.append(
                Verdict(
                    eta_key(factor, label),
                    np.where(decided, "explains variance", NO_EVIDENCE),
                    eta,
                    nan,
                    nan,
                    adjusted[:, k],
                    "repeated-measures ANOVA of the seeds' means per level (Greenhouse-Geisser), "
                    f"Benjamini-Yekutieli over the exploratory family, q < {ALPHA:g}",
                )
            )
    return found


def _share_eta(values: np.ndarray, counts: np.ndarray, level_of: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """eta^2 over the runs of s_exp's shares (B, S, m) by the setups' levels."""
    S, m = values.shape[1:]
    return eta_squared(values.reshape(len(counts), -1), np.tile(counts, S), np.repeat(level_of, m))


def report_verdicts(panel: Panel, counts: np.ndarray, margins: dict[str, float] = MARGINS) -> list[Verdict]:
    """Every verdict of the stability report: the paper's claims where its axes are present, and the comparisons
    of every factor the sweep varies, with ``margins`` (metric -> its equivalence margin)."""
    return [*paper_claims(panel, counts, margins), *factor_comparisons(panel, counts, margins)]


def matched_rows(panel: Panel, factor: str, a: str, b: str) -> tuple[list[int], list[int]]:
    """The panel rows of the setups at level ``a`` and at level ``b`` of ``factor`` that differ only in it, matched
    in order (empty where no setup at ``a`` has a partner at ``b``)."""
    return _pairs(_grouping(panel, factor), a, b)


def _grouping(panel: Panel, factor: str) -> tuple[list[str], list[str]]:
    """Each setup's other params (as one key) and its level of ``factor``."""
    others = [c for c in panel.setups.columns if c not in ("setup", factor)]
    key = ["|".join(row) for row in panel.setups[others].astype(str).to_numpy().tolist()]
    return key, panel.setups[factor].astype(str).tolist()


def _pairs(grouping: tuple[list[str], list[str]], a: str, b: str) -> tuple[list[int], list[int]]:
    key, level = grouping
    rows_a = {k: i for i, k in enumerate(key) if level[i] == str(a)}
    rows_b = {k: i for i, k in enumerate(key) if level[i] == str(b)}
    common = [k for k in rows_a if k in rows_b]
    return [rows_a[k] for k in common], [rows_b[k] for k in common]


def level_comparison(
    panel: Panel,
    counts: np.ndarray,
    factor: str,
    a: str,
    b: str,
    metrics: Sequence[str],
    label: str | None = None,
    margins: dict[str, float] = MARGINS,
) -> list[Verdict]:
    """Level ``a`` against level ``b`` of one factor, per run metric (or s_exp as each run's share of eqs. 7-9, with
    the jackknife's standard error), with the seed as the unit: each seed's mean difference over the setups that
    differ only in ``factor`` (paired t-test over the seeds), Bonferroni over ``metrics`` with CIs at the same level.
    Outcome: "<a> higher", "<a> lower", ``EQUIVALENT`` (within the metric's margin) or ``NO_EVIDENCE``."""
    ia, ib = matched_rows(panel, factor, a, b)
    if not ia:
        return []
    alpha = ALPHA / len(metrics)
    name = label or f"{factor}: {a} vs {b}"
    verdicts = []
    for metric in metrics:
        values, u = _run_values(panel, counts, metric)
        x = seed_means(values[:, ia] - values[:, ib], np.arange(len(ia)))
        mean, se, p = paired_t(x, np.zeros_like(x), counts, u)
        adjusted = np.minimum(p * len(metrics), 1.0)
        df = _df(x, counts)
        low, high = _interval(mean, se, df, alpha)
        margin = margins.get(metric, np.nan)
        verdicts.append(
            Verdict(
                f"{name}, {metric}",
                _comparison(mean, low, high, adjusted < ALPHA, margin, f"{a} higher", f"{a} lower"),
                mean,
                low,
                high,
                adjusted,
                f"paired t-test over seeds, Bonferroni over the metrics, p < {ALPHA:g}; CI at {1 - alpha:.1%}"
                + (f"; equivalent where it lies within ±{margin:g}" if np.isfinite(margin) else ""),
                margin=margin,
                seed_sd=se * np.sqrt(df + 1),
                alpha=alpha,
            )
        )
    return verdicts
