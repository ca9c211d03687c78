"""The factor comparisons' error rates: s_exp's jackknife standard error, and the family of each factor's tests
against its most stable level (chosen on the data), checked by simulation under a null."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as scipy_stats

from src.analysis import metrics
from src.analysis.panel import Panel, moments, omega_squared, repeated_measures_anova, u_statistic_scale
from src.analysis.verdicts import (
    ALPHA,
    BATCH,
    CAPACITY,
    EQUIVALENT,
    MAX_LEVELS,
    NO_EVIDENCE,
    PRIMARY_ALPHA,
    claim_1,
    comparison_key,
    eta_key,
    factor_comparisons,
    rank_key,
    report_verdicts,
)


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


def _two_level_jobs(seeds_b: range, rng: np.random.Generator) -> pd.DataFrame:
    """lr "1" (seeds 0-5, noise 10) steadier than lr "2" (seeds ``seeds_b``, noise 40), rising curves."""
    rows = []
    for lr, noise, seeds in (("1", 10, range(6)), ("2", 40, seeds_b)):
        for seed in seeds:
            curve = np.clip(np.linspace(20, 180, 25) + rng.normal(0, noise, 25), 0, 200)
            rows.append({"setup": lr, "seed": seed, "params": {"agent.lr": lr}, "returns": curve})
    return pd.DataFrame(rows)


def _per_seed(jobs: pd.DataFrame, lr: str, metric) -> pd.Series:
    at = jobs[jobs["setup"] == lr].set_index("seed")["returns"]
    return at.map(lambda c: metric(c, 0.0, 200.0))


def _jackknife_difference(jobs: pd.DataFrame) -> tuple[float, float]:
    """s_exp of lr 2 minus lr 1 and its delete-one-seed jackknife standard error, by brute force."""
    curves = {lr: np.stack(jobs[jobs["setup"] == lr]["returns"].to_list()) for lr in ("1", "2")}

    def difference(c):
        return metrics.experiment_stability(c["2"], 0, 200) - metrics.experiment_stability(c["1"], 0, 200)

    left_out = np.array([difference({lr: np.delete(c, j, 0) for lr, c in curves.items()}) for j in range(6)])
    return difference(curves), float(np.sqrt(5 / 6 * ((left_out - left_out.mean()) ** 2).sum()))


def test_a_factors_family_is_every_pair_and_anova_under_benjamini_yekutieli_by_hand():
    """Two levels, six seeds each, paired by seed: each metric's comparison is a paired t-test over the seeds (s_exp
    with the jackknife's standard error), its repeated-measures ANOVA on 2 levels is the same test (F = t^2), and
    the six are one Benjamini-Yekutieli family; each CI is the t interval at the family's false-coverage level."""
    jobs = _two_level_jobs(range(6), np.random.default_rng(3))
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    found = {v.key: v for v in factor_comparisons(panel, panel.observed())}
    raw, tests = [], {}
    for label, metric in (("s_conv", metrics.convergence_stability), ("stable gain", metrics.stable_gain)):
        x, y = _per_seed(jobs, "2", metric), _per_seed(jobs, "1", metric)
        reference = scipy_stats.ttest_rel(x, y)
        raw += [reference.pvalue] * 2
        tests[label] = (x.mean() - y.mean(), (x - y).std(ddof=1) / np.sqrt(6))
    estimate, se = _jackknife_difference(jobs)
    raw += [2 * scipy_stats.t.sf(abs(estimate / se), 5)] * 2
    tests["s_exp"] = (estimate, se)
    adjusted = scipy_stats.false_discovery_control(raw, method="by")
    expected = dict(zip(("s_conv", "stable gain", "s_exp"), adjusted[::2], strict=True))
    decided = sum(p < ALPHA for p in adjusted)
    level = max(decided, 1) * ALPHA / (6 * (1 + 1 / 2 + 1 / 3 + 1 / 4 + 1 / 5 + 1 / 6))
    for label, (estimate, se) in tests.items():
        test = found[comparison_key("agent.lr", "2", "1", label)]
        assert test.rule.startswith("paired") and test.estimate[0] == pytest.approx(estimate)
        assert test.p[0] == pytest.approx(expected[label], rel=1e-9)
        assert found[eta_key("agent.lr", label)].p[0] == pytest.approx(expected[label], rel=1e-9)
        half = scipy_stats.t.ppf(1 - level / 2, 5) * se
        assert (test.low[0], test.high[0]) == pytest.approx((estimate - half, estimate + half), rel=1e-9)


def test_levels_without_common_seeds_are_compared_by_welch_over_the_seeds():
    jobs = _two_level_jobs(range(6, 12), np.random.default_rng(3))
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    found = {v.key: v for v in factor_comparisons(panel, panel.observed())}
    x, y = _per_seed(jobs, "2", metrics.convergence_stability), _per_seed(jobs, "1", metrics.convergence_stability)
    test = found[comparison_key("agent.lr", "2", "1", "s_conv")]
    assert test.rule.startswith("Welch") and test.estimate[0] == pytest.approx(x.mean() - y.mean())
    assert test.p[0] >= scipy_stats.ttest_ind(x, y, equal_var=False).pvalue  # then adjusted for the family


def test_the_repeated_measures_anova_equals_pingouins():
    """pingouin 0.7.0's rm_anova(dv, within, subject, correction=True) on these 8 seeds x 4 levels gave F 1.503686,
    p (Greenhouse-Geisser, eps 0.58788) 0.25856."""
    rng = np.random.default_rng(1)
    y = rng.normal(size=(8, 4)) + np.arange(4) * 0.3 + rng.normal(size=(8, 1))
    y[:, 2] += rng.normal(size=8) * 2
    f, p = repeated_measures_anova(y[None], np.ones((1, 8)))
    assert f[0] == pytest.approx(1.503686, rel=1e-6) and p[0] == pytest.approx(0.25856, rel=1e-4)
    # a seed drawn twice weighs as two seeds
    twice = np.vstack([y, y[:1]])
    assert repeated_measures_anova(twice[None], np.ones((1, 9)))[1] == pytest.approx(
        repeated_measures_anova(y[None], np.array([[2.0] + [1.0] * 7]))[1]
    )
    # one distinct seed, however often drawn, tests nothing
    assert np.isnan(repeated_measures_anova(y[None], np.array([[5.0] + [0.0] * 7]))[1][0])


def test_omega_squared_hand_computed():
    # groups {1, 2, 3} and {4, 5, 6}: SS_between 13.5, SS_total 17.5, MS_within 4 / 4 = 1: (13.5 - 1) / 18.5
    n_s, s1, s2 = np.ones((1, 6)), np.arange(1.0, 7)[None], np.arange(1.0, 7)[None] ** 2
    assert omega_squared(n_s, s1, s2, np.array([0, 0, 0, 1, 1, 1]))[0] == pytest.approx(12.5 / 18.5)
    # no effect beyond chance: omega^2 goes below 0 where eta^2 is still positive
    assert omega_squared(n_s, s1, s2, np.array([0, 1, 0, 1, 0, 1]))[0] < 0


def _grid_jobs(rng: np.random.Generator, seeds: int, batch_effect: float) -> pd.DataFrame:
    rows = []
    for capacity in (100, 500, 1000):
        for batch in (10, 50):
            for seed in range(seeds):
                noise = 10 + batch_effect * (batch == 50) + 5 * (capacity == 100)
                curve = np.clip(np.linspace(20, 180, 20) + rng.normal(0, noise, 20), 0, 200)
                params = {"replay.capacity": str(capacity), "agent.batch_size": str(batch)}
                rows.append({"setup": f"{capacity}-{batch}", "seed": seed, "params": params, "returns": curve})
    return pd.DataFrame(rows)


def test_claim_1_is_the_omega_squared_difference_with_its_seed_jackknife():
    jobs = _grid_jobs(np.random.default_rng(0), 5, 30.0)
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    part = next(v for v in claim_1(panel, panel.observed()) if v.key.startswith("claim 1, s_conv"))

    def difference(frame: pd.DataFrame) -> float:
        s_conv = np.array([metrics.convergence_stability(c, 0, 200) for c in frame["returns"]])
        groups = {key: np.array([float(p[key]) for p in frame["params"]]) for key in (BATCH, CAPACITY)}
        ones = np.ones((1, len(s_conv)))
        omega = {key: omega_squared(ones, s_conv[None], s_conv[None] ** 2, g)[0] for key, g in groups.items()}
        return omega[BATCH] - omega[CAPACITY]

    left_out = np.array([difference(jobs[jobs["seed"] != j]) for j in range(5)])
    se = np.sqrt(4 / 5 * ((left_out - left_out.mean()) ** 2).sum())
    assert part.estimate[0] == pytest.approx(difference(jobs))
    half = scipy_stats.t.ppf(1 - PRIMARY_ALPHA / 2, 4) * se
    assert (part.low[0], part.high[0]) == pytest.approx((part.estimate[0] - half, part.estimate[0] + half))
    assert part.p[0] == pytest.approx(2 * scipy_stats.t.sf(abs(part.estimate[0] / se), 4))


def test_experiment_stability_left_out_by_seed_is_that_of_the_other_seeds():
    jobs = _grid_jobs(np.random.default_rng(1), 4, 0.0)
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    counts = np.array([[1.0, 2.0, 0.0, 1.0]])
    left_out = panel.experiment_stability_leave_one_out(counts)
    for k, without in enumerate(([0.0, 2, 0, 1], [1.0, 1, 0, 1], None, [1.0, 2, 0, 0])):
        if without is None:  # seed 2 is not in the draw
            assert np.isnan(left_out[0, k]).all()
        else:
            np.testing.assert_allclose(left_out[0, k], panel.experiment_stability(np.array([without]))[0])


@settings(max_examples=25, deadline=None)
@given(st.integers(3, 8), st.floats(0.0, 40.0), st.integers(0, 2**32 - 1))
def test_every_interval_agrees_with_its_verdict_on_every_draw(seeds, effect, seed):
    """No undecided row (no evidence, or equivalent within its margin) has an interval that excludes 0, and no
    decided row one that includes it: for the claims' parts and every factor comparison, on the sweep and on
    resamples of its seeds. An equivalent row's interval lies within its margin."""
    rng = np.random.default_rng(seed)
    panel = Panel.from_jobs(_grid_jobs(rng, seeds, effect), 0.0, 200.0)
    draws = np.vstack([panel.observed(), rng.multinomial(seeds, np.full(seeds, 1 / seeds), size=15)])
    for v in report_verdicts(panel, draws):
        if v.descriptive or np.isnan(v.low).all():
            continue
        decided = ~np.isin(v.outcome, [NO_EVIDENCE, EQUIVALENT])
        excludes = (v.low > 0) | (v.high < 0)
        tested = ~np.isnan(v.p)
        assert (decided[tested] == excludes[tested]).all(), v.key
        equivalent = v.outcome == EQUIVALENT
        assert ((v.low[equivalent] > -v.margin) & (v.high[equivalent] < v.margin)).all(), v.key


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


@settings(max_examples=15, deadline=None)
@given(st.integers(2, 4), st.integers(3, 6), st.integers(0, 2**32 - 1))
def test_factor_ranks_are_a_permutation_and_tests_are_differences_of_the_ranked_means(levels, seeds, seed):
    rng = np.random.default_rng(seed)
    rows = [
        {"setup": str(k), "seed": s, "params": {"agent.lr": str(k)}, "returns": rng.uniform(0, 200, 12)}
        for k in range(levels)
        for s in range(seeds)
    ]
    panel = Panel.from_jobs(pd.DataFrame(rows), 0.0, 200.0)
    counts = rng.multinomial(seeds, np.full(seeds, 1 / seeds), size=20).astype(float)
    found = {v.key: v for v in factor_comparisons(panel, counts)}
    for label in ("s_conv", "s_exp", "stable gain"):
        ranks = np.stack([found[rank_key("agent.lr", str(k), label)].outcome for k in range(levels)], axis=-1)
        assert all(sorted(row) == [f"rank {r}" for r in range(1, levels + 1)] for row in ranks)
        observed = {v.key: v for v in factor_comparisons(panel, panel.observed())}
        means = {k: observed[rank_key("agent.lr", str(k), label)].estimate[0] for k in range(levels)}
        best = max(means, key=means.get)
        for k in set(range(levels)) - {best}:
            test = observed[comparison_key("agent.lr", str(k), str(best), label)]
            assert test.estimate[0] == pytest.approx(means[k] - means[best]) and test.estimate[0] <= 0


def test_a_setup_that_diverges_often_does_not_look_stable():
    """lr "2" diverges on 4 of its 6 seeds, with the flat returns of an agent stuck on one action: left out, its 2
    other runs rank it first; counted at the worst value, it ranks last, and its divergence rate differs."""
    rng = np.random.default_rng(0)
    jobs = _two_level_jobs(range(6), rng).assign(diverged=False)
    stuck = (jobs["setup"] == "2") & (jobs["seed"] < 4)
    jobs.loc[stuck, "returns"] = pd.Series([np.full(25, 9.0)] * int(stuck.sum()), index=jobs.index[stuck])
    jobs.loc[stuck, "diverged"] = True
    worst = Panel.from_jobs(jobs, 0.0, 200.0)
    assert worst.diverged.sum() == 4 and (worst.values["convergence_stability"][worst.diverged] == 0).all()
    found = {v.key: v for v in factor_comparisons(worst, worst.observed())}
    assert found[rank_key("agent.lr", "2", "s_conv")].outcome[0] == "rank 2"
    assert found[comparison_key("agent.lr", "2", "1", "s_exp")].estimate[0] < 0
    assert found["factor agent.lr: divergence rate differs between levels"].estimate[0] == pytest.approx(4 / 6)
    flat = np.full(25, 9.0)
    assert metrics.convergence_stability(flat, 0, 200) == 1.0  # what dropping nothing and counting it as is gives
    dropped = Panel.from_jobs(jobs, 0.0, 200.0, diverged="drop")
    assert (
        dropped.values["convergence_stability"].shape == (2, 6) and np.isnan(dropped.values["stable_gain"][1, :4]).all()
    )
    with pytest.raises(ValueError, match="diverged must be one of"):
        Panel.from_jobs(jobs, 0.0, 200.0, diverged="keep")
