"""The verdicts' error rates on a realistic grid, by simulation: 4 capacities x 3 minibatch sizes, whose runs of one
seed share a seed effect and seed x factor effects (common random numbers), as a sweep's runs do.

A sweep of m seeds is one row of counts over a panel of many independent seeds (a block of m ones), so one call of
a verdict function evaluates every simulated sweep at once.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from src.analysis.panel import Panel
from src.analysis.verdicts import (
    ALPHA,
    BATCH,
    CAPACITY,
    CLAIM_1,
    CLAIM_2,
    EQUIVALENT,
    NO_EVIDENCE,
    PRIMARY_ALPHA,
    STABILITY,
    claim_1,
    claim_2,
    factor_comparisons,
    level_comparison,
    rank_key,
)

CAPACITIES, BATCHES = (50, 500, 1000, 5000), (10, 50, 100)
SETUPS = [(c, b) for c in CAPACITIES for b in BATCHES]


def _effects(null: bool) -> tuple[np.ndarray, np.ndarray]:
    """Each setup's true mean of the per-run metrics and of s_exp: none under the null, else minibatch 10 steadier
    (and capacity 50 less steady) by about a seed's spread."""
    if null:
        return np.zeros(len(SETUPS)), np.zeros(len(SETUPS))
    per_run = np.array([0.6 * (b == 10) - 0.3 * (c == 50) for c, b in SETUPS])
    return per_run, 0.5 * per_run


def simulated_panel(seeds: int, rng: np.random.Generator, null: bool) -> Panel:
    """Per-run values: the setup's mean, a seed effect shared by all setups (sd 1), seed x capacity and seed x
    minibatch effects (sd 0.5 each) and the run's own noise (sd 0.5). s_exp's pairs: the setup's mean, each seed's
    effect on its pairs (shared by all setups, sd 0.5, and per minibatch, sd 0.25) and the pair's own noise, so a
    setup's eqs. 7-9 value is a U-statistic with a seed effect."""
    per_run, s_exp = _effects(null)
    capacity = np.array([CAPACITIES.index(c) for c, _ in SETUPS])
    batch = np.array([BATCHES.index(b) for _, b in SETUPS])
    values = {}
    for metric in ("convergence_stability", "stable_gain"):
        seed = rng.normal(0, 1.0, seeds)
        by_capacity, by_batch = rng.normal(0, 0.5, (len(CAPACITIES), seeds)), rng.normal(0, 0.5, (len(BATCHES), seeds))
        noise = rng.normal(0, 0.5, (len(SETUPS), seeds))
        values[metric] = per_run[:, None] + seed + by_capacity[capacity] + by_batch[batch] + noise
    effect = rng.normal(0, 0.5, seeds) + rng.normal(0, 0.25, (len(BATCHES), seeds))[batch]  # (S, m)
    noise = rng.normal(0, 0.3, (len(SETUPS), seeds, seeds))
    pairwise = s_exp[:, None, None] + effect[:, :, None] + effect[:, None, :] + (noise + noise.transpose(0, 2, 1)) / 2
    for s in range(len(SETUPS)):
        np.fill_diagonal(pairwise[s], np.nan)
    setups = pd.DataFrame(
        {
            "setup": [f"{c}-{b}" for c, b in SETUPS],
            CAPACITY: [str(c) for c, _ in SETUPS],
            BATCH: [str(b) for _, b in SETUPS],
        }
    )
    return Panel(setups, np.arange(seeds), values, pairwise)


def sweeps(panel: Panel, seeds: int) -> np.ndarray:
    """Counts (N, N m): sweep i takes the i-th block of m seeds."""
    n = panel.n_seeds // seeds
    return np.kron(np.eye(n), np.ones((1, seeds)))


def true_level_means(null: bool) -> dict[tuple[str, str, str], float]:
    """(factor, level, metric label) -> the level's true mean over its setups."""
    per_run, s_exp = _effects(null)
    found = {}
    for factor, index in ((CAPACITY, 0), (BATCH, 1)):
        for level in {str(setup[index]) for setup in SETUPS}:
            rows = [k for k, setup in enumerate(SETUPS) if str(setup[index]) == level]
            for metric, label in STABILITY.items():
                found[(factor, level, label)] = float(
                    (s_exp if metric == "experiment_stability" else per_run)[rows].mean()
                )
    return found


def error_rates(seeds: int, sweeps_per_block: int, blocks: int, seed: int) -> dict[str, float]:
    """Coverage of the 95 % CIs (each level's mean; minibatch 10 - 50 on s_conv, a comparison fixed in advance) on
    sweeps with effects, and the rate of any exploratory rejection and of each primary verdict on null sweeps."""
    rng = np.random.default_rng(seed)
    hits: dict[str, list[np.ndarray]] = {}
    for null in (False, True):
        truth = true_level_means(null)
        per_run, _ = _effects(null)
        rows_10 = [k for k, (_, b) in enumerate(SETUPS) if b == 10]
        rows_50 = [k for k, (_, b) in enumerate(SETUPS) if b == 50]
        difference = per_run[rows_10].mean() - per_run[rows_50].mean()
        for _ in range(blocks):
            panel = simulated_panel(seeds * sweeps_per_block, rng, null)
            counts = sweeps(panel, seeds)
            if not null:
                found = {v.key: v for v in factor_comparisons(panel, counts)}
                for (factor, level, label), mean in truth.items():
                    v = found[rank_key(factor, level, label)]
                    hits.setdefault(f"level mean, {label}", []).append((v.low <= mean) & (mean <= v.high))
                (fixed,) = level_comparison(panel, counts, BATCH, "10", "50", ["convergence_stability"])
                hits.setdefault("minibatch 10 - 50", []).append((fixed.low <= difference) & (difference <= fixed.high))
                continue
            exploratory = [v for v in factor_comparisons(panel, counts) if not v.descriptive]
            decided = np.logical_or.reduce([~np.isin(v.outcome, [NO_EVIDENCE, EQUIVALENT]) for v in exploratory])
            hits.setdefault("exploratory: any rejection", []).append(decided)
            primary = {v.key: v for v in [*claim_1(panel, counts), *claim_2(panel, counts)]}
            hits.setdefault("claim 1 supported", []).append(primary[CLAIM_1].outcome == "supported")
            for key, v in primary.items():
                if key.startswith("claim 2: s_"):
                    directed = ~np.isin(v.outcome, [NO_EVIDENCE, EQUIVALENT])
                    hits.setdefault("claim 2 part: any direction", []).append(directed)
            hits.setdefault("claim 2 supported", []).append(primary[CLAIM_2].outcome == "supported")
    return {key: float(np.mean(np.concatenate(parts))) for key, parts in hits.items()}


def _bound(rate: float, n: int) -> float:
    """rate plus 2.33 binomial standard errors (a one-sided 99 % bound)."""
    return rate + 2.33 * np.sqrt(rate * (1 - rate) / n)


def _check(rates: dict[str, float], sweeps: int) -> None:
    for key, rate in rates.items():
        if key.startswith("level mean") or key.startswith("minibatch"):
            assert 0.93 <= rate <= 0.97, (key, rate, rates)
        elif key.startswith("exploratory"):
            assert rate <= _bound(ALPHA, sweeps), (key, rate, rates)
        else:  # a primary verdict: each part at PRIMARY_ALPHA two-sided
            assert rate <= _bound(PRIMARY_ALPHA, sweeps), (key, rate, rates)


def test_at_10_seeds_every_ci_covers_and_every_test_keeps_its_error_rate():
    """600 sweeps with effects and 600 null sweeps of 10 seeds. Before the seed was the unit everywhere (runs of a
    level counted as independent, the factor family Holm over runs), the same simulation gave: level means covered
    76 % (s_conv) and 76 % (stable gain), minibatch 10 - 50 79 %, an exploratory rejection in 62 % of null sweeps
    and a claim 2 comparison decided in 34 % of them (500 sweeps each)."""
    _check(error_rates(10, sweeps_per_block=100, blocks=6, seed=10), 600)


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [5, 20])
def test_at_5_and_20_seeds_every_ci_covers_and_every_test_keeps_its_error_rate(seeds):
    """1,000 sweeps with effects and 1,000 null sweeps at each size."""
    per_block = 1000 // seeds
    _check(error_rates(seeds, sweeps_per_block=per_block, blocks=1000 // per_block, seed=seeds), 1000)
