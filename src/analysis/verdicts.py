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
from scipy import stats

from src.analysis.panel import Panel, eta_squared, paired_t, welch_t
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


def _t_interval(mean: np.ndarray, se: np.ndarray, n: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore"):
        half = stats.t.ppf(1 - ALPHA / 2, np.maximum(np.asarray(n) - 1, 1)) * se
    return mean - half, mean + half


def _levels(panel: Panel, factor: str) -> np.ndarray:
    return panel.setups[factor].astype(float).to_numpy()


def claim_1(panel: Panel, counts: np.ndarray) -> list[Verdict]:
    """The paper's claim 1: minibatch size explains more variance than capacity (eta^2, one-way ANOVA), with
    ANOVA p < 0.05, for convergence stability per run and experiment stability per setup."""
    if not {CAPACITY, BATCH} <= set(panel.setups) or min(panel.setups[[CAPACITY, BATCH]].nunique()) < 2:
        return []
    batch, capacity = _levels(panel, BATCH), _levels(panel, CAPACITY)
    B, m = counts.shape
    s_conv = np.broadcast_to(panel.values["convergence_stability"], (B, *panel.values["convergence_stability"].shape))
    w_conv = np.broadcast_to(counts[:, None, :], s_conv.shape).reshape(B, -1)
    s_conv = s_conv.reshape(B, -1)
    s_exp = panel.experiment_stability(counts)
    parts = []
    for name, x, w, repeat in [
        ("s_conv per run", s_conv, w_conv, m),
        ("s_exp per setup", s_exp, np.ones_like(s_exp), 1),
    ]:
        eta_b, p_b = eta_squared(x, w, np.repeat(batch, repeat))
        eta_c, _ = eta_squared(x, w, np.repeat(capacity, repeat))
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


def claim_2(panel: Panel, counts: np.ndarray) -> list[Verdict]:
    """The paper's claim 2: minibatch 10 is the most stable. s_conv of minibatch 10 against each other
    minibatch (at capacity 500, else pooled over capacities; paired by capacity and seed), and s_exp per
    capacity (paired by capacity); Holm over the family. Supported where 10 beats every other minibatch, by
    Welch's tests (the paper's unpaired rule) and by paired t-tests (common random numbers)."""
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
    s_exp = panel.experiment_stability(counts)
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
    return [
        Verdict(
            CLAIM_2_WELCH,
            np.where(welch_all, "supported", "not supported"),
            smallest,
            nan,
            nan,
            np.max(welch_holm, axis=-1),
            "minibatch 10 beats every other minibatch, Welch's t-test, Holm p < 0.05, both metrics",
        ),
        Verdict(
            CLAIM_2_PAIRED,
            np.where(paired_all, "supported", "not supported"),
            smallest,
            nan,
            nan,
            np.max(paired_holm, axis=-1),
            "minibatch 10 beats every other minibatch, paired t-test, Holm p < 0.05, both metrics",
        ),
        *verdicts,
    ]


def paper_claims(panel: Panel, counts: np.ndarray) -> list[Verdict]:
    """The paper's two claims, where the sweep has the paper's axes."""
    return [*claim_1(panel, counts), *claim_2(panel, counts)]


def report_verdicts(panel: Panel, counts: np.ndarray) -> list[Verdict]:
    """Every verdict of the stability report."""
    return paper_claims(panel, counts)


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
    others = [c for c in panel.setups.columns if c not in ("setup", factor)]
    key = panel.setups[others].astype(str).agg("|".join, axis=1) if others else panel.setups["setup"].map(lambda _: "")
    level = panel.setups[factor].astype(str)
    rows_a = {k: i for i, k in enumerate(key) if level.iloc[i] == str(a)}
    rows_b = {k: i for i, k in enumerate(key) if level.iloc[i] == str(b)}
    common = [k for k in rows_a if k in rows_b]
    if not common:
        return []
    ia, ib = [rows_a[k] for k in common], [rows_b[k] for k in common]
    B, m = counts.shape
    w = np.tile(counts, len(common))
    tests = []
    for metric in metrics:
        values = panel.values[metric]
        x = np.broadcast_to(values[ia].reshape(-1), (B, len(common) * m))
        y = np.broadcast_to(values[ib].reshape(-1), (B, len(common) * m))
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
