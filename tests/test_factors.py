"""The factor comparisons' error rates: s_exp's jackknife standard error, and the family of each factor's tests
against its most stable level (chosen on the data), checked by simulation under a null."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from src.analysis import metrics
from src.analysis.panel import Panel, moments, u_statistic_scale
from src.analysis.verdicts import ALPHA, MAX_LEVELS, comparison_key, factor_comparisons


def _jackknife_se(curves: np.ndarray) -> float:
    """The delete-one-run jackknife standard error of eqs. 7-9, by brute force."""
    n = len(curves)
    left_out = np.array([metrics.experiment_stability(np.delete(curves, j, axis=0), 0.0, 200.0) for j in range(n)])
    return float(np.sqrt((n - 1) / n * ((left_out - left_out.mean()) ** 2).sum()))


def _shares(curves: np.ndarray) -> np.ndarray:
    jobs = pd.DataFrame(
        [{"setup": "a", "seed": j, "params": {"agent.lr": "1"}, "returns": c} for j, c in enumerate(curves)]
    )
    return Panel.from_jobs(jobs, 0.0, 200.0).run_experiment_stability(np.ones((1, len(curves))))[0, 0]


def test_u_statistic_scale_hand_computed():
    # n = 4: 2 (n - 1) / (n - 2) = 3; n = 10: 18 / 8; fewer than 3 seeds: no jackknife
    assert u_statistic_scale(4) == 3.0 and u_statistic_scale(10) == pytest.approx(2.25)
    assert np.isnan(u_statistic_scale(2))


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 8), st.integers(2, 12), st.integers(0, 2**32 - 1))
def test_the_shares_standard_error_is_the_jackknife_of_experiment_stability(runs, episodes, seed):
    curves = np.random.default_rng(seed).uniform(0, 200, (runs, episodes))
    shares = _shares(curves)
    n, mean, var = moments(shares[None], np.ones((1, runs)))
    assert mean[0] == pytest.approx(metrics.experiment_stability(curves, 0.0, 200.0))
    assert u_statistic_scale(n[0]) * np.sqrt(var[0] / n[0]) == pytest.approx(_jackknife_se(curves), rel=1e-9)


def test_an_s_exp_comparison_takes_the_jackknife_of_the_difference_by_seed():
    rng = np.random.default_rng(3)
    a, b = rng.uniform(0, 200, (6, 10)), rng.uniform(50, 150, (6, 10))
    jobs = pd.DataFrame(
        [
            {"setup": lr, "seed": j, "params": {"agent.lr": lr}, "returns": c}
            for lr, curves in (("1", a), ("2", b))
            for j, c in enumerate(curves)
        ]
    )
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    found = {v.key: v for v in factor_comparisons(panel, panel.observed())}
    (test,) = [v for v in found.values() if v.key.endswith("(the most stable), s_exp")]
    other, best = re.match(r"factor agent.lr=(\S+) vs (\S+) ", test.key).groups()
    assert test.key == comparison_key("agent.lr", other, best, "s_exp") and test.rule.startswith("paired")
    curves = {"1": a, "2": b}
    difference = [
        metrics.experiment_stability(np.delete(curves[other], j, 0), 0, 200)
        - metrics.experiment_stability(np.delete(curves[best], j, 0), 0, 200)
        for j in range(6)
    ]
    se = np.sqrt(5 / 6 * ((np.asarray(difference) - np.mean(difference)) ** 2).sum())
    expected = metrics.experiment_stability(curves[other], 0, 200) - metrics.experiment_stability(curves[best], 0, 200)
    assert test.estimate[0] == pytest.approx(expected)
    half = (test.high[0] - test.low[0]) / 2  # the t interval on n - 1 = 5 degrees of freedom
    assert half == pytest.approx(se * 2.5705818366147395, rel=1e-6)


def _null_sweep(rng: np.random.Generator, levels: int, seeds: int, episodes: int = 50) -> pd.DataFrame:
    """Learning curves that do not depend on the level: a logistic rise at a time with a part common to the
    seed's runs (as a seed's common random numbers give), plus noise."""
    common = rng.normal(size=seeds)
    rows = []
    for level in range(levels):
        for seed in range(seeds):
            rise = 20 + 8 * (0.5 * common[seed] + 0.5 * rng.normal())
            curve = 200 / (1 + np.exp(-(np.arange(episodes) - rise) / 4)) + rng.normal(0, 15, episodes)
            params = {"agent.lr": str(level)}
            rows.append({"setup": str(level), "seed": seed, "params": params, "returns": np.clip(curve, 0, 200)})
    return pd.DataFrame(rows)


def _null_rates(levels: int, seeds: int, sweeps: int, seed: int) -> dict[tuple[str, str], float]:
    """(kind, metric) -> share of null sweeps in which it rejected: "any" of the factor's tests against its most
    stable level (the family-wise error), or its "eta^2" test."""
    rng = np.random.default_rng(seed)
    hits: dict[tuple[str, str], list[bool]] = {}
    for _ in range(sweeps):
        panel = Panel.from_jobs(_null_sweep(rng, levels, seeds), 0.0, 200.0)
        rejected: dict[tuple[str, str], bool] = {}
        for v in factor_comparisons(panel, panel.observed()):
            if "the most stable" in v.key:
                key = ("any", v.key.rsplit(", ", 1)[-1])
            elif "eta^2" in v.key:
                key = ("eta^2", re.search(r"variance of (.*) explained", v.key).group(1))
            else:
                continue
            rejected[key] = rejected.get(key, False) or bool(v.p[0] < ALPHA)
        for key, hit in rejected.items():
            hits.setdefault(key, []).append(hit)
    return {key: float(np.mean(v)) for key, v in hits.items()}


@pytest.mark.slow
@pytest.mark.parametrize(("levels", "sweeps"), [(2, 2000), (4, 600)])
def test_under_a_null_each_factors_tests_keep_their_error_rate(levels, sweeps):
    """At most alpha plus 2.33 binomial standard errors (a one-sided 99 % bound) for every metric's family of
    tests against the most stable level and its eta^2. Before the jackknife and the pairwise family, s_exp's
    tests rejected in 6.9 % (2 levels) and the families of 4 levels in 7-8 % of 2,000 and 500 null sweeps."""
    rates = _null_rates(levels, seeds=10, sweeps=sweeps, seed=levels)
    bound = ALPHA + 2.33 * np.sqrt(ALPHA * (1 - ALPHA) / sweeps)
    assert len(rates) == 6, rates  # s_conv, s_exp and stable gain, each "any" and "eta^2"
    assert all(rate <= bound for rate in rates.values()), (bound, rates)


def test_a_continuous_param_is_not_compared_level_by_level():
    """An Optuna study gives each trial its own lr: 25 levels of one setup each are not ranked; the 2-level
    factor beside it is."""
    rng = np.random.default_rng(0)
    rows = [
        {"setup": f"{k}", "seed": seed, "params": {"agent.lr": str(0.001 * (k + 1)), "agent.batch_size": str(k % 2)},
         "returns": rng.uniform(0, 200, 10)}
        for k in range(MAX_LEVELS + 5)
        for seed in range(3)
    ]  # fmt: skip
    panel = Panel.from_jobs(pd.DataFrame(rows), 0.0, 200.0)
    keys = [v.key for v in factor_comparisons(panel, panel.observed())]
    assert not [k for k in keys if "agent.lr" in k]
    assert any(k.startswith("factor agent.batch_size=") for k in keys)
