"""Every verdict the report makes, as a pure function of a panel and a draw of its seeds.

A verdict function takes a ``Panel`` and counts (B, m), how often each seed is drawn, and returns one
``Verdict`` per question with B outcomes. The observed sweep is the draw of all ones; the replication
probability, the seeds needed and the sequential looks (``src.analysis.replication``) call the same
function on other draws, so every verdict here gets all three.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from src.analysis.panel import (
    Panel,
    eta_squared,
    eta_squared_runs,
    moments,
    paired_t,
    standard_error_scale,
    welch,
    welch_t,
)
from src.analysis.stats import holm

ALPHA = 0.05
CAPACITY, BATCH = "replay.capacity", "agent.batch_size"
CLAIM_1 = "claim 1: minibatch size matters more than replay buffer size"
CLAIM_2_WELCH = "claim 2: minibatch 10 is the most stable (Welch)"
CLAIM_2_PAIRED = "claim 2: minibatch 10 is the most stable (paired)"


@dataclass(frozen=True)
class Verdict:
    """One question's answer on B draws of seeds."""

    key: str  # the question, the same on every draw
    outcome: np.ndarray  # (B,) labels, e.g. "supported" / "not supported", "10 more stable" / "no difference"
    estimate: np.ndarray  # (B,) the effect the outcome rests on (a mean difference, or an eta^2 difference)
    low: np.ndarray  # (B,) its 95 % CI (NaN where none)
    high: np.ndarray
    p: np.ndarray  # (B,) the p-value the outcome uses (Holm-adjusted where the question is one of a family)
    rule: str  # the decision rule, in words


VerdictFunction = Callable[[Panel, np.ndarray], list[Verdict]]


def _direction(estimate: np.ndarray, p: np.ndarray, more: str, less: str, none: str) -> np.ndarray:
    """``more`` where p < ALPHA and the estimate is positive, ``less`` where negative, else ``none``."""
    decided = p < ALPHA
    return np.where(decided & (estimate > 0), more, np.where(decided & (estimate < 0), less, none))


def _interval(mean: np.ndarray, se: np.ndarray, df: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """The 95 % t interval of a mean with standard error ``se`` on ``df`` degrees of freedom (at least 1)."""
    with np.errstate(invalid="ignore"):
        half = stats.t.ppf(1 - ALPHA / 2, np.maximum(np.asarray(df), 1)) * se
    return mean - half, mean + half


def _t_interval(mean: np.ndarray, se: np.ndarray, n: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    return _interval(mean, se, np.asarray(n) - 1)


def _levels(panel: Panel, factor: str) -> np.ndarray:
    return panel.setups[factor].astype(float).to_numpy()


def claim_1(panel: Panel, counts: np.ndarray, s_exp: np.ndarray | None = None) -> list[Verdict]:
    """The paper's claim 1: minibatch size explains more variance than capacity (eta^2, one-way ANOVA), with
    ANOVA p < 0.05, for convergence stability per run and experiment stability per setup. ``s_exp``: the draws'
    experiment stability (B, S), where the caller has it already."""
    if not {CAPACITY, BATCH} <= set(panel.setups) or min(panel.setups[[CAPACITY, BATCH]].nunique()) < 2:
        return []
    batch, capacity = _levels(panel, BATCH), _levels(panel, CAPACITY)
    B = len(counts)
    s_conv = panel.values["convergence_stability"]
    s_exp = panel.experiment_stability(counts) if s_exp is None else s_exp
    parts = []
    for name, eta in [
        ("s_conv per run", lambda groups: eta_squared_runs(s_conv, counts, groups)),
        ("s_exp per setup", lambda groups: eta_squared(s_exp, np.ones_like(s_exp), groups)),
    ]:
        eta_b, p_b = eta(batch)
        eta_c, _ = eta(capacity)
        holds = (eta_b > eta_c) & (p_b < ALPHA)
        nan = np.full(B, np.nan)
        parts.append(
            Verdict(
                f"claim 1, {name}: minibatch explains more variance than capacity",
                np.where(holds, "yes", "no"),
                eta_b - eta_c,
                nan,
                nan,
                p_b,
                "eta^2 minibatch > eta^2 capacity and ANOVA p (minibatch) < 0.05",
            )
        )
    supported = np.logical_and.reduce([v.outcome == "yes" for v in parts])
    overall = Verdict(
        CLAIM_1,
        np.where(supported, "supported", "not supported"),
        np.minimum(*(v.estimate for v in parts)),
        np.full(B, np.nan),
        np.full(B, np.nan),
        np.maximum(*(v.p for v in parts)),
        "both parts hold",
    )
    return [overall, *parts]


def claim_2(panel: Panel, counts: np.ndarray, s_exp: np.ndarray | None = None) -> list[Verdict]:
    """The paper's claim 2: minibatch 10 is the most stable. s_conv of minibatch 10 against each other
    minibatch (at capacity 500, else pooled over capacities; paired by capacity and seed), and s_exp per
    capacity (paired by capacity); Holm over the family. Supported where 10 beats every other minibatch, by
    Welch's tests (the paper's unpaired rule) and by paired t-tests (common random numbers). ``s_exp`` as for
    ``claim_1``."""
    if not {CAPACITY, BATCH} <= set(panel.setups):
        return []
    batch, capacity = _levels(panel, BATCH), _levels(panel, CAPACITY)
    at_500 = capacity == 500
    unit = at_500 if len(np.unique(batch[at_500])) >= 2 else np.ones_like(at_500)
    where = "at capacity 500" if unit is at_500 else "pooled over capacities"
    others = sorted(b for b in np.unique(batch[unit]) if b != 10)
    if 10 not in set(batch[unit]) or not others:
        return []
    B, m = counts.shape
    s_conv = panel.values["convergence_stability"]
    s_exp = panel.experiment_stability(counts) if s_exp is None else s_exp
    comparisons = []  # (key, x, y, weights), each (B, pairs)
    for b in others:
        caps = sorted(set(capacity[unit & (batch == 10)]) & set(capacity[unit & (batch == b)]))
        rows_a = [np.flatnonzero(unit & (batch == 10) & (capacity == c))[0] for c in caps]
        rows_b = [np.flatnonzero(unit & (batch == b) & (capacity == c))[0] for c in caps]
        x = np.broadcast_to(s_conv[rows_a].reshape(-1), (B, len(caps) * m))
        y = np.broadcast_to(s_conv[rows_b].reshape(-1), (B, len(caps) * m))
        w = np.tile(counts, len(caps))
        comparisons.append((f"s_conv, minibatch 10 vs {int(b)} ({where}, per seed)", x, y, w))
    if len(np.unique(capacity)) >= 2:
        for b in others:
            caps = sorted(set(capacity[batch == 10]) & set(capacity[batch == b]))
            rows_a = [np.flatnonzero((batch == 10) & (capacity == c))[0] for c in caps]
            rows_b = [np.flatnonzero((batch == b) & (capacity == c))[0] for c in caps]
            x, y = s_exp[:, rows_a], s_exp[:, rows_b]
            comparisons.append((f"s_exp, minibatch 10 vs {int(b)} (per capacity)", x, y, np.ones_like(x)))
    tests = []  # (key, paired mean difference, its se, paired p, complete pairs, Welch p)
    for key, x, y, w in comparisons:
        mean, se, p = paired_t(x, y, w)
        tests.append((key, mean, se, p, np.where(np.isnan(x - y), 0.0, w).sum(-1), welch_t(x, y, w, w)[1]))
    paired_holm = holm(np.stack([t[3] for t in tests], axis=-1))
    welch_holm = holm(np.stack([t[5] for t in tests], axis=-1))
    verdicts = []
    for k, (key, mean, se, _, n, _) in enumerate(tests):
        low, high = _t_interval(mean, se, n)
        verdicts.append(
            Verdict(
                f"claim 2: {key}",
                _direction(mean, paired_holm[:, k], "10 more stable", "10 less stable", "no difference"),
                mean,
                low,
                high,
                paired_holm[:, k],
                "paired t-test, Holm over the claim's comparisons, p < 0.05",
            )
        )
    welch_all = np.logical_and.reduce([(t[1] > 0) & (welch_holm[:, k] < ALPHA) for k, t in enumerate(tests)])
    paired_all = np.logical_and.reduce([v.outcome == "10 more stable" for v in verdicts])
    nan = np.full(B, np.nan)
    smallest = np.min(np.stack([t[1] for t in tests]), axis=0)
    overall = [
        Verdict(
            key,
            np.where(holds, "supported", "not supported"),
            smallest,
            nan,
            nan,
            np.max(adjusted, axis=-1),
            f"minibatch 10 beats every other minibatch, {test}, Holm p < 0.05, both metrics",
        )
        for key, holds, adjusted, test in [
            (CLAIM_2_WELCH, welch_all, welch_holm, "Welch's t-test"),
            (CLAIM_2_PAIRED, paired_all, paired_holm, "paired t-test"),
        ]
    ]
    return [*overall, *verdicts]


def paper_claims(panel: Panel, counts: np.ndarray) -> list[Verdict]:
    """The paper's two claims, where the sweep has the paper's axes."""
    s_exp = panel.experiment_stability(counts)
    return [*claim_1(panel, counts, s_exp), *claim_2(panel, counts, s_exp)]


STABILITY = {"convergence_stability": "s_conv", "experiment_stability": "s_exp", "stable_gain": "stable gain"}
FACTOR_PREFIX = "factor "  # every key of factor_comparisons starts with it


def rank_key(factor: str, level: str, label: str) -> str:
    return f"{FACTOR_PREFIX}{factor}={level}: rank by {label}"


def comparison_key(factor: str, level: str, best: str, label: str) -> str:
    return f"{FACTOR_PREFIX}{factor}={level} vs {best} (the most stable), {label}"


def eta_key(factor: str, label: str) -> str:
    return f"{FACTOR_PREFIX}{factor}: variance of {label} explained (eta^2)"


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


def _runs_of(values: np.ndarray, counts: np.ndarray, rows: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The runs of the setups ``rows`` as (B, rows x m) values and their weights, the seeds' counts."""
    return values[:, rows].reshape(len(counts), -1), np.tile(counts, len(rows))


def _seed_means(values: np.ndarray, rows: Sequence[int]) -> np.ndarray:
    """(B, m): each seed's mean over the setups ``rows`` (NaN where it has no run there): for shares of eqs. 7-9
    the seed is the unit, as a seed's runs share its pairs with every other seed."""
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a seed with no run at these setups: NaN
        return np.nanmean(values[:, rows], axis=1)


def _units(values: np.ndarray, counts: np.ndarray, rows: Sequence[int], u: bool) -> tuple[np.ndarray, np.ndarray]:
    """A level's units and their weights: its runs, or for s_exp's shares its seeds (``_seed_means``)."""
    return (_seed_means(values, rows), counts) if u else _runs_of(values, counts, rows)


def _level_means(values: np.ndarray, counts: np.ndarray, rows: dict[str, np.ndarray], u: bool) -> dict:
    """level -> (mean, CI low, CI high) over its units on each draw (t interval; the jackknife's for shares)."""
    found = {}
    for level, index in rows.items():
        n, mean, var = moments(*_units(values, counts, index, u))
        with np.errstate(invalid="ignore", divide="ignore"):
            found[level] = (mean, *_interval(mean, standard_error_scale(n, u) * np.sqrt(var / n), n - 1))
    return found


def _against(
    counts: np.ndarray, values: tuple[np.ndarray, np.ndarray, bool], grouping: tuple, pair: tuple, rows: dict
) -> tuple:
    """Level ``pair[0]`` against the most stable level ``pair[1]`` on one metric (``values``: its per-run values on
    the draws and on the observed sweep, and whether they are s_exp's shares): paired by seed and the other params
    where the sweep has at least 2 such pairs, Welch's t-test on all their runs otherwise; for shares the units are
    seeds (each seed's mean over the pairs, or over the level's setups) with the jackknife's standard error.
    (how, difference, low, high, p)."""
    (drawn, seen, u), (level, best) = values, pair
    ia, ib = _pairs(grouping, level, best)
    if ia and np.count_nonzero(~np.isnan(seen[0, ia] - seen[0, ib])) >= 2:
        difference = drawn[:, ia] - drawn[:, ib]
        x, w = _units(difference, counts, np.arange(len(ia)), u)
        mean, se, p = paired_t(x, np.zeros_like(x), w, u)
        n = np.where(np.isnan(x), 0.0, w).sum(-1)
        return ("paired", mean, *_t_interval(mean, se, n), p)
    (x, wx), (y, wy) = _units(drawn, counts, rows[level], u), _units(drawn, counts, rows[best], u)
    mean, se, df, p = welch(x, y, wx, wy, u)
    return ("Welch", mean, *_interval(mean, se, df), p)


def _variance_explained(values: np.ndarray, counts: np.ndarray, levels: np.ndarray, u: bool) -> tuple:
    """(eta^2, p) of the per-run values by the setups' ``levels`` of a factor: one-way ANOVA over the runs; for
    s_exp's shares eta^2 over the runs and p from the ANOVA of the seeds' means per level, F over the jackknife's
    scale squared (``eta_squared``)."""
    if not u:  # the same values on every draw
        return eta_squared_runs(values[0], counts, levels)
    eta, _ = eta_squared(*_runs_of(values, counts, np.arange(values.shape[1])), np.repeat(levels, counts.shape[1]))
    names = np.unique(levels)
    means = np.concatenate([_seed_means(values, np.flatnonzero(levels == name)) for name in names], axis=-1)
    _, p = eta_squared(means, np.tile(counts, len(names)), np.repeat(names, counts.shape[1]), u_statistic=True)
    return eta, p


def factor_comparisons(panel: Panel, counts: np.ndarray) -> list[Verdict]:
    """For every param the sweep varies (in at most ``MAX_LEVELS`` levels) and each stability metric (s_conv,
    s_exp, stable gain, all per run): its levels ranked, each with its mean and 95 % CI; each level against the
    most stable one (chosen on the observed sweep, so the keys are the same on every draw: paired t-test by seed
    and the other params where seeds pair, Welch's otherwise, Holm as over every pair of the factor's levels);
    eta^2 of the factor with its one-way ANOVA p; and, where several factors vary, which explains most variance
    (the paper's claim 1, generalised). s_exp's tests take seeds as units, with the jackknife's standard error
    (``u_statistic_scale``)."""
    factors = compared_factors(panel)
    groupings = {factor: _grouping(panel, factor) for factor in factors}
    B = len(counts)
    nan = np.full(B, np.nan)
    found: list[Verdict] = []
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
                        "rank of the mean over the level's runs (1: most stable)",
                    )
                )
            # the best is chosen on the data, so its comparisons are a data-chosen subset of the k (k - 1) / 2
            # pairwise ones: Holm with that family's size keeps the family-wise error (``stats.holm``)
            tests = [
                (level, *_against(counts, (values, seen, u), groupings[factor], (level, best), rows))
                for level in rows
                if level != best
            ]
            if tests:
                pairs = len(rows) * (len(rows) - 1) // 2
                adjusted = holm(np.stack([t[5] for t in tests], axis=-1), family=pairs)
                for k, (level, how, mean, low, high, _) in enumerate(tests):
                    found.append(
                        Verdict(
                            comparison_key(factor, level, best, label),
                            _direction(mean, adjusted[:, k], "more stable", "less stable", "no difference"),
                            mean,
                            low,
                            high,
                            adjusted[:, k],
                            f"{how} t-test, Holm as over every pair of the factor's levels, p < 0.05",
                        )
                    )
            eta, p = _variance_explained(values, counts, level_of, u)
            etas.append(eta)
            found.append(
                Verdict(
                    eta_key(factor, label),
                    np.where(p < ALPHA, "explains variance", "no evidence"),
                    eta,
                    nan,
                    nan,
                    p,
                    "one-way ANOVA over the runs, p < 0.05"
                    + (" (for s_exp: of the seeds' means per level, jackknife F)" if u else ""),
                )
            )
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
                )
            )
    return found


def report_verdicts(panel: Panel, counts: np.ndarray) -> list[Verdict]:
    """Every verdict of the stability report: the paper's claims where its axes are present, and the comparisons
    of every factor the sweep varies."""
    return [*paper_claims(panel, counts), *factor_comparisons(panel, counts)]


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
) -> list[Verdict]:
    """Level ``a`` against level ``b`` of one factor, per run metric: the runs of setups that differ only in
    ``factor`` are paired by those setups' other params and the seed (paired t-test over the pairs, Holm over
    ``metrics``). Outcome: "<a> higher", "<a> lower" or "no difference"."""
    ia, ib = matched_rows(panel, factor, a, b)
    if not ia:
        return []
    B, m = counts.shape
    w = np.tile(counts, len(ia))
    tests = []
    for metric in metrics:
        values = panel.values[metric]
        x = np.broadcast_to(values[ia].reshape(-1), (B, len(ia) * m))
        y = np.broadcast_to(values[ib].reshape(-1), (B, len(ia) * m))
        n = np.where(~np.isnan(x - y), w, 0.0).sum(-1)
        tests.append((metric, *paired_t(x, y, w), n))
    adjusted = holm(np.stack([t[3] for t in tests], axis=-1))
    name = label or f"{factor}: {a} vs {b}"
    verdicts = []
    for k, (metric, mean, se, _, n) in enumerate(tests):
        low, high = _t_interval(mean, se, n)
        verdicts.append(
            Verdict(
                f"{name}, {metric}",
                _direction(mean, adjusted[:, k], f"{a} higher", f"{a} lower", "no difference"),
                mean,
                low,
                high,
                adjusted[:, k],
                "paired t-test by setup and seed, Holm over the metrics, p < 0.05",
            )
        )
    return verdicts
