"""The seed panel's weighted statistics, the verdict functions and their replication probability and seeds needed."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as scipy_stats

from src.analysis import metrics, stats
from src.analysis.panel import Panel, eta_squared, eta_squared_runs, moments, paired_t, welch
from src.analysis.replication import predictive_counts, reliability, seeds_needed
from src.analysis.verdicts import (
    CLAIM_1,
    CLAIM_2,
    EQUIVALENT,
    MARGINS,
    NO_EVIDENCE,
    PRIMARY_ALPHA,
    claim_1,
    claim_2,
    level_comparison,
    paper_claims,
)

counts_and_values = st.integers(3, 12).flatmap(
    lambda m: st.tuples(
        st.lists(st.integers(0, 4), min_size=m, max_size=m).filter(lambda c: sum(1 for x in c if x) >= 2),
        st.lists(st.floats(-5, 5, allow_nan=False), min_size=m, max_size=m),
        st.lists(st.floats(-5, 5, allow_nan=False), min_size=m, max_size=m),
    )
)


def _expand(counts, values):
    return np.repeat(np.asarray(values, dtype=float), np.asarray(counts, dtype=int))


@settings(max_examples=60, deadline=None)
@given(counts_and_values)
def test_weighted_tests_equal_scipy_on_the_expanded_sample(data):
    counts, x, y = (np.asarray(v, dtype=float) for v in data)
    ex, ey = _expand(counts, x), _expand(counts, y)
    n, mean, var = moments(x[None], counts[None])
    assert n[0] == len(ex) and mean[0] == pytest.approx(ex.mean()) and var[0] == pytest.approx(ex.var(ddof=1), abs=1e-9)
    difference, _, p = paired_t(x[None], y[None], counts[None])
    assert difference[0] == pytest.approx((ex - ey).mean(), abs=1e-12)
    if np.ptp(ex - ey) > 1e-6:
        assert p[0] == pytest.approx(scipy_stats.ttest_rel(ex, ey).pvalue, rel=1e-6, abs=1e-12)
    *_, p = welch(x[None], y[None], counts[None], counts[None])
    if min(np.ptp(ex), np.ptp(ey)) > 1e-6:
        assert p[0] == pytest.approx(scipy_stats.ttest_ind(ex, ey, equal_var=False).pvalue, rel=1e-6, abs=1e-12)


def test_paired_t_hand_computed_and_degenerate():
    # differences 1, 2, 3: mean 2, sd 1, se 1/sqrt(3), t = 2 sqrt(3), df 2
    mean, se, p = paired_t(np.array([[2.0, 4.0, 6.0]]), np.array([[1.0, 2.0, 3.0]]), np.ones((1, 3)))
    assert mean[0] == 2.0 and se[0] == pytest.approx(1 / np.sqrt(3))
    assert p[0] == pytest.approx(2 * scipy_stats.t.sf(2 * np.sqrt(3), 2))
    _, _, p = paired_t(np.array([[1.0, 1.0]]), np.array([[1.0, 1.0]]), np.ones((1, 2)))  # identical: p = 1
    assert p[0] == 1.0
    _, _, p = paired_t(np.array([[2.0, 2.0]]), np.array([[1.0, 1.0]]), np.ones((1, 2)))  # constant shift: p = 0
    assert p[0] == 0.0
    _, _, p = paired_t(np.array([[2.0, np.nan]]), np.array([[1.0, 1.0]]), np.ones((1, 2)))  # one pair: no test
    assert np.isnan(p[0])
    # one seed drawn three times is one unit, not three: no test, not "decided" at p = 0
    _, _, p = paired_t(np.array([[2.0, 5.0]]), np.array([[1.0, 1.0]]), np.array([[3.0, 0.0]]))
    assert np.isnan(p[0])


def test_eta_squared_where_only_rounding_is_left():
    """Groups each constant: SS_within is rounding, F infinite, p = 0 (scipy's f_oneway: hypothesis found p = 1 from
    a sign flipped by rounding). Every value the same: nothing to explain, eta^2 = 0 and no test."""
    groups = np.array([0, 0, 1, 1, 2, 2])
    constant_groups = np.array([[0.25, 0.25, 0.1875, 0.1875, 0.1875, 0.1875]])
    all_same = np.full((1, 6), 0.2)
    eta, p = eta_squared(constant_groups, np.ones((1, 6)), groups)
    assert eta[0] == pytest.approx(1.0) and p[0] == 0.0
    eta, p = eta_squared(all_same, np.ones((1, 6)), groups)
    assert eta[0] == 0.0 and np.isnan(p[0])
    per_setup = constant_groups.reshape(3, 2), all_same.reshape(3, 2)
    eta, p = eta_squared_runs(per_setup[0], np.ones((1, 2)), np.arange(3))
    assert eta[0] == pytest.approx(1.0) and p[0] == 0.0
    eta, p = eta_squared_runs(per_setup[1], np.ones((1, 2)), np.arange(3))
    assert eta[0] == 0.0 and np.isnan(p[0])
    assert stats.variance_explained(all_same[0], groups)[0] == 0.0


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0, 1, allow_nan=False), min_size=6, max_size=6),
    st.lists(st.integers(1, 3), min_size=6, max_size=6),
)
def test_eta_squared_equals_the_unweighted_anova_on_the_expanded_sample(values, counts):
    groups = np.array([0, 0, 1, 1, 2, 2])
    ex, eg = _expand(counts, values), _expand(counts, groups)
    eta, p = eta_squared(np.asarray(values)[None], np.asarray(counts, dtype=float)[None], groups)
    eta_ref, p_ref = stats.variance_explained(ex, eg)
    assert eta[0] == pytest.approx(eta_ref, abs=1e-9)
    if np.isfinite(p_ref):
        assert p[0] == pytest.approx(p_ref, rel=1e-6, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0, 1, allow_nan=False), min_size=12, max_size=12),
    st.lists(st.integers(0, 3), min_size=3, max_size=3).filter(lambda c: sum(c) >= 2),
)
def test_eta_squared_of_runs_from_setup_sums_equals_the_anova_of_every_drawn_run(values, counts):
    runs = np.asarray(values).reshape(4, 3)  # 4 setups x 3 seeds
    runs[3, 2] = np.nan  # a missing run
    groups = np.array([0, 0, 1, 1])
    c = np.asarray(counts, dtype=float)
    eta, p = eta_squared_runs(runs, c[None], groups)
    expanded = [
        (v, g)
        for row, g in zip(runs, groups, strict=True)
        for v, k in zip(row, c, strict=True)
        for _ in range(int(k))
        if not np.isnan(v)
    ]
    eta_ref, p_ref = stats.variance_explained([v for v, _ in expanded], [g for _, g in expanded])
    assert eta[0] == pytest.approx(eta_ref, abs=1e-9)
    if np.isfinite(p_ref):
        assert p[0] == pytest.approx(p_ref, rel=1e-5, abs=1e-9)


def _jobs(curves: dict[tuple, np.ndarray], names=("replay.capacity", "agent.batch_size")) -> pd.DataFrame:
    """A job table from {(setup params..., seed): curve}."""
    rows = []
    for key, curve in curves.items():
        *setup, seed = key
        params = dict(zip(names, map(str, setup), strict=True))
        rows.append({"setup": "|".join(map(str, setup)), "seed": seed, "params": params, "returns": curve})
    return pd.DataFrame(rows)


def test_experiment_stability_of_a_draw_never_pairs_a_seed_with_itself():
    rng = np.random.default_rng(0)
    curves = {(500, 10, s): rng.uniform(0, 200, 8) for s in range(3)}
    panel = Panel.from_jobs(_jobs(curves), 0.0, 200.0)
    stacked = np.stack(list(curves.values()))
    observed = panel.experiment_stability(panel.observed())
    assert observed[0, 0] == pytest.approx(metrics.experiment_stability(stacked, 0.0, 200.0))
    # seed 0 twice, seed 1 once: the two (0, 1) pairs, never (0, 0)
    drawn = panel.experiment_stability(np.array([[2.0, 1.0, 0.0]]))
    assert drawn[0, 0] == pytest.approx(metrics.experiment_stability(stacked[:2], 0.0, 200.0))
    assert np.isnan(panel.experiment_stability(np.array([[3.0, 0.0, 0.0]]))[0, 0])  # one distinct seed: no pair


def _grid(effect: float, seeds: int, rng: np.random.Generator, noise: float = 20.0) -> pd.DataFrame:
    """A 2 x 2 grid (capacity 100/500, minibatch 10/50) whose minibatch-10 curves are ``effect`` steadier."""
    curves = {}
    for capacity in (100, 500):
        for batch in (10, 50):
            for seed in range(seeds):
                jitter = noise * (1 + (batch == 50) * effect)
                curves[(capacity, batch, seed)] = np.clip(100 + rng.normal(0, jitter, 20).cumsum() / 4, 0, 200)
    return _jobs(curves)


def test_the_observed_claim_2_tests_equal_the_reports_tests():
    jobs = _grid(1.0, 6, np.random.default_rng(3))
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    found = {v.key: v for v in claim_2(panel, panel.observed())}
    at_500 = jobs[[p["replay.capacity"] == "500" for p in jobs["params"]]]
    s_conv = {
        b: at_500[[p["agent.batch_size"] == b for p in at_500["params"]]].set_index("seed")["returns"]
        for b in ("10", "50")
    }
    x = s_conv["10"].map(lambda c: metrics.convergence_stability(c, 0.0, 200.0))
    y = s_conv["50"].map(lambda c: metrics.convergence_stability(c, 0.0, 200.0))
    reference = scipy_stats.ttest_rel(x, y)
    verdict = found["claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"]
    assert verdict.estimate[0] == pytest.approx(x.mean() - y.mean())
    # a paired t-test over the seeds, its CI at 97.5 % (the two claims share alpha = 0.05)
    assert verdict.p[0] == pytest.approx(reference.pvalue)
    interval = reference.confidence_interval(0.975)
    assert (verdict.low[0], verdict.high[0]) == pytest.approx((interval.low, interval.high))


def test_a_draw_with_ties_is_tested_on_the_seeds_it_draws_as_a_new_sweep_of_as_many_seeds():
    """A predictive draw of 6 seeds from a population of the observed seeds has ties; it stands for a new sweep of
    6 seeds, so claim 1's jackknife t-test takes 5 degrees of freedom, as claim 2's paired t-tests do, not one
    per distinct seed. Fewer than 3 distinct seeds still test nothing."""
    panel = Panel.from_jobs(_grid(1.0, 6, np.random.default_rng(3)), 0.0, 200.0)
    counts = np.array([[2.0, 2.0, 1.0, 1.0, 0.0, 0.0], [3.0, 3.0, 0.0, 0.0, 0.0, 0.0]])
    parts = [v for v in claim_1(panel, counts) if v.se is not None]
    assert {
        float(df) for v in [*parts, *(v for v in claim_2(panel, counts) if v.se is not None)] for df in v.df[:1]
    } == {5.0}
    for v in parts:
        assert v.p[0] == pytest.approx(2 * scipy_stats.t.sf(abs(v.estimate[0] / v.se[0]), 5))
        half = scipy_stats.t.ppf(1 - PRIMARY_ALPHA / 2, 5) * v.se[0]
        assert (v.low[0], v.high[0]) == pytest.approx((v.estimate[0] - half, v.estimate[0] + half))
        assert np.isnan(v.p[1]) and v.outcome[1] == NO_EVIDENCE


def test_claims_need_the_papers_axes():
    rng = np.random.default_rng(0)
    jobs = _jobs({("0.001", s): rng.uniform(0, 200, 10) for s in range(4)}, names=("agent.lr",))
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    assert paper_claims(panel, panel.observed()) == []
    assert claim_1(Panel.from_jobs(_grid(0.5, 3, rng), 0.0, 200.0), np.ones((1, 3)))[0].key.startswith("claim 1")


def test_a_clear_effect_replicates_and_a_null_one_needs_no_fewer_seeds():
    rng = np.random.default_rng(5)
    panel = Panel.from_jobs(_grid(4.0, 10, rng), 0.0, 200.0)
    found = {r.verdict.key: r for r in reliability(panel, claim_2, resamples=200, curve_resamples=100)}
    clear = found["claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"]
    assert clear.outcome == "10 more stable" and clear.replication > 0.9
    assert clear.curve.iloc[-1] > clear.curve.iloc[0]  # more seeds, more often decided the same way
    assert clear.needed[0.8] is not None and clear.needed[0.8] <= 20


def test_replication_in_worker_processes_equals_it_here(monkeypatch):
    """The draws' chunks are evaluated in forked workers: every outcome, curve point and seeds-needed is the same as
    in one process, in the same order."""
    from src.analysis import replication

    panel = Panel.from_jobs(_grid(1.0, 6, np.random.default_rng(2)), 0.0, 200.0)
    here = reliability(panel, paper_claims, resamples=600, curve_resamples=300, seeds_grid=(5, 20))
    monkeypatch.setattr(replication, "parallel_map", lambda function, items, per_worker: list(map(function, items)))
    serial = reliability(panel, paper_claims, resamples=600, curve_resamples=300, seeds_grid=(5, 20))
    assert [r.verdict.key for r in here] == [r.verdict.key for r in serial]
    for a, b in zip(here, serial, strict=True):
        np.testing.assert_equal((a.replication, a.needed), (b.replication, b.needed))  # NaN equals NaN
        pd.testing.assert_series_equal(a.curve, b.curve)


def test_draws_evaluated_in_smaller_chunks_give_the_same_outcomes(monkeypatch):
    """A sweep of many seeds evaluates fewer draws at once (``CHUNK_VALUES``): each draw's outcomes are its own."""
    from src.analysis import replication

    panel = Panel.from_jobs(_grid(1.0, 6, np.random.default_rng(4)), 0.0, 200.0)
    draws = [
        predictive_counts(6, 6, 40, np.random.default_rng(1)),
        predictive_counts(6, 10, 7, np.random.default_rng(2)),
    ]
    whole = replication.outcomes(panel, paper_claims, draws)
    monkeypatch.setattr(replication, "CHUNK_VALUES", 3 * 4 * 6)  # 3 draws of the 4 setups x 6 seeds at a time
    for a, b in zip(whole, replication.outcomes(panel, paper_claims, draws), strict=True):
        assert a.keys() == b.keys() and len(a) > 0
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def test_seeds_needed_hand_cases():
    curve = pd.Series([0.5, 0.7, 0.85, 0.79, 0.9, 0.96], index=[5, 10, 20, 30, 50, 100])
    assert seeds_needed(curve, 0.8) == 50  # it dips below 0.8 at 30, so from 50 on
    assert seeds_needed(curve, 0.95) == 100
    assert seeds_needed(curve, 0.97) is None
    assert seeds_needed(curve, 0.4) == 5


def test_draws_have_the_asked_size():
    rng = np.random.default_rng(0)
    counts = predictive_counts(10, 37, 50, rng)
    assert counts.shape == (50, 10) and (counts.sum(1) == 37).all()


def test_level_comparison_pairs_setups_that_differ_only_in_the_factor():
    curves = {}
    for double in ("true", "false"):
        for batch in (10, 50):
            for seed in range(8):
                base = np.random.default_rng([batch, seed]).uniform(50, 150, 12)  # the pair's common part
                curves[(double, batch, seed)] = base + (30 if double == "true" else 0)
    jobs = _jobs(curves, names=("agent.double", "agent.batch_size"))
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    (verdict,) = level_comparison(panel, panel.observed(), "agent.double", "true", "false", ["mean_return"])
    assert verdict.outcome[0] == "true higher"
    assert verdict.estimate[0] == pytest.approx(30.0)
    assert verdict.low[0] == pytest.approx(30.0) and verdict.high[0] == pytest.approx(30.0)  # every pair: +30


def _two_setups(x: np.ndarray) -> Panel:
    """A panel of two setups, f=a with per-seed mean returns x and f=b at 0: the simulations' world."""
    setups = pd.DataFrame({"setup": ["a", "b"], "f": ["a", "b"]})
    n = len(x)
    return Panel(setups, np.arange(n), {"mean_return": np.stack([x, np.zeros(n)])}, np.full((2, n, n), np.nan))


def _a_against_b(panel: Panel, counts: np.ndarray):
    return level_comparison(panel, counts, "f", "a", "b", ["mean_return"])


@pytest.mark.slow
def test_the_predicted_replication_is_calibrated_by_simulation():
    """Effects d ~ N(0, 0.7^2) and unit noise; from 10 seeds, predict P(same verdict) at n seeds, then run a fresh
    experiment of n seeds: on average over 200 such worlds, predicted and observed agree within 0.08 (the
    Monte-Carlo standard error of the observed share is about 0.035)."""
    rng = np.random.default_rng(0)
    panel_of, verdict = _two_setups, _a_against_b
    predicted, observed = {10: [], 50: []}, {10: [], 50: []}
    for _ in range(200):
        d = rng.normal(0, 0.7)
        panel = panel_of(rng.normal(d, 1, 10))
        (seen,) = verdict(panel, panel.observed())
        for n in predicted:
            (drawn,) = verdict(panel, predictive_counts(10, n, 200, rng))
            predicted[n].append(np.mean(drawn.outcome == seen.outcome[0]))
            fresh = panel_of(rng.normal(d, 1, n))
            observed[n].append(verdict(fresh, fresh.observed())[0].outcome[0] == seen.outcome[0])
    for n in predicted:
        assert abs(np.mean(predicted[n]) - np.mean(observed[n])) < 0.08, n


@pytest.mark.slow
def test_a_deciding_sweeps_prediction_is_calibrated_where_the_effect_is_clear_and_runs_high_near_the_threshold():
    """docs/analysis.md: over the 10-seed sweeps that decide, the mean predicted replication meets the share of new
    10-seed sweeps that decide the same way where the effect is clear (d = 1.4: about 0.97), and runs high where few
    sweeps decide (d = 0.3: about 0.12), the winner's curse."""
    rng = np.random.default_rng(1)

    def verdict_of(x: np.ndarray, counts: np.ndarray | None = None):
        panel = _two_setups(x)
        return _a_against_b(panel, panel.observed() if counts is None else counts)[0]

    for d, within in [(1.4, True), (0.3, False)]:
        truth = np.mean([verdict_of(rng.normal(d, 1, 10)).outcome[0] == "a higher" for _ in range(1000)])
        predicted = []
        while len(predicted) < 40:
            x = rng.normal(d, 1, 10)
            if verdict_of(x).outcome[0] == "a higher":
                drawn = verdict_of(x, predictive_counts(10, 10, 200, rng))
                predicted.append(np.mean(drawn.outcome == "a higher"))
        assert bool(abs(np.mean(predicted) - truth) < 0.1) is within, (d, np.mean(predicted), truth)
        if not within:
            assert np.mean(predicted) > truth + 0.3


def test_the_seeds_document_checks_each_verdict_on_disjoint_sets():
    from src.documents.seeds_needed import dqn_section, grid_section, seed_sets, status, survival

    jobs = _grid(3.0, 8, np.random.default_rng(4))
    assert [sorted(s["seed"].unique()) for s in seed_sets(jobs, 4)] == [[0, 1, 2, 3], [4, 5, 6, 7]]
    lines, summary = grid_section("50", jobs, 4)
    text = "\n".join(lines)
    assert "every verdict on 8 seeds, and on 2 disjoint sets of 4" in text
    key = "claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"
    assert summary[key]["outcome"] == "10 more stable" and summary[key]["sets"] == 2
    assert 0 <= summary[key]["agree"] <= 2 and summary[key]["first"] in ("10 more stable", "no evidence", "equivalent")
    assert "nan" not in text.split("Predicted from the first")[1]  # the prediction at the sets' own size exists
    double = jobs.assign(params=[p | {"agent.double": "true"} for p in jobs["params"]])
    single = _grid(0.0, 8, np.random.default_rng(5))
    single["params"] = [p | {"agent.double": "false"} for p in single["params"]]
    single["setup"] += "|dqn"  # a setup is all its params
    lines, dqn = dqn_section(double, single, 8, 4)
    assert set(dqn) == {"convergence_stability", "stable_gain", "mean_return", "final_return", "experiment_stability"}
    assert all(0 <= s["agree"] <= s["sets"] == 2 for s in dqn.values())
    assert any(line.startswith("| final_return | ") for line in lines)
    found = survival({"50": summary, "300": summary}, dqn, 8, 4)
    assert sum(line.startswith("- claim") and "(the paper: supported)" in line for line in found) == 2
    assert sum(line.startswith("- 300 episodes, Double DQN vs DQN, ") for line in found) == 5
    # a conclusion survives when the seeds agree with it, and 8 of 10 disjoint sets do; else it is named
    assert status("supported", "supported", 8, 10, 100, 10) == "survives"
    held = "holds on 100 seeds, but 10 seeds do not show it reliably"
    assert status("supported", "supported", 7, 10, 100, 10) == held
    assert status("supported", "not supported", 9, 10, 100, 10) == "a draw: 100 seeds say not supported"


def test_the_seeds_document_gives_what_seeds_auto_decided_and_at_how_many_seeds():
    from src.analysis.sequential import Plan, decide_jobs
    from src.documents.seeds_needed import auto_section

    jobs = _grid(3.0, 20, np.random.default_rng(5))
    jobs["params"] = [p | {"env.r_min": "0", "env.r_max": "200"} for p in jobs["params"]]
    text = "\n".join(auto_section(jobs, 12.0, 10.0, {CLAIM_1: {"outcome": "supported"}}))
    assert text.startswith("## Seeds added until decided: `seeds=auto` at 50 episodes")
    assert "ran 20 seeds (80 runs): 12 s for the command here, 10 s from its first job's start" in text
    for d in decide_jobs(jobs, Plan()):
        row = f"| {d.key} | {d.outcome if d.decided else 'open at 20 seeds'} | {d.seeds or '–'} |"
        assert row in text
    assert f"on all the seeds of the 50-episode grid above: {CLAIM_1}: supported." in text


def test_the_seeds_document_checks_the_coverage_of_each_sets_cis():
    from src.documents.seeds_needed import coverage_section

    jobs = _grid(3.0, 8, np.random.default_rng(4))
    text = "\n".join(coverage_section("50", jobs, 4))
    assert text.startswith("### 50 episodes: do the CIs of 4 seeds cover the value on 8 seeds?")
    # claim 2: s_conv and s_exp, 10 vs 50: 2 comparisons x 2 sets; each factor: 1 level against the best x 2 sets
    assert "| claim 2's comparisons (97.5% CIs) | 4 | " in text
    for factor in ("replay.capacity", "agent.batch_size"):
        for label in ("s_conv", "s_exp", "stable gain"):
            assert f"| {factor}: each level − the most stable, {label} (95 % CIs) | 2 | " in text


@given(st.integers(2, 30).flatmap(lambda m: st.tuples(st.just(m), st.integers(1, m))), st.integers(0, 2**32 - 1))
def test_subset_counts_draw_each_seed_at_most_once(m_and_size, seed):
    from src.documents.seeds_needed import subset_counts

    m, size = m_and_size
    counts = subset_counts(m, size, 20, np.random.default_rng(seed))
    assert counts.shape == (20, m) and set(np.unique(counts)) <= {0.0, 1.0} and (counts.sum(axis=1) == size).all()


def test_a_draw_of_ones_and_zeros_gives_the_verdicts_of_its_seeds_alone():
    """The calibration's truth evaluates random sets of seeds as draws of the whole panel (counts 1 and 0): each
    verdict, estimate and p equals the verdict on a panel of those seeds alone."""
    from src.documents.seeds_needed import subset_counts

    jobs = _grid(1.0, 9, np.random.default_rng(6))
    full = Panel.from_jobs(jobs, 0.0, 200.0)
    counts = subset_counts(9, 5, 4, np.random.default_rng(0))
    drawn = {v.key: v for v in paper_claims(full, counts)}
    for row, chosen in enumerate(counts):
        alone = Panel.from_jobs(jobs[jobs["seed"].isin(full.seeds[chosen > 0])], 0.0, 200.0)
        for v in paper_claims(alone, alone.observed()):
            assert drawn[v.key].outcome[row] == v.outcome[0], v.key
            assert drawn[v.key].estimate[row] == pytest.approx(v.estimate[0], rel=1e-9, abs=1e-12), v.key
            assert drawn[v.key].p[row] == pytest.approx(v.p[0], rel=1e-6, abs=1e-12), v.key


def test_the_seeds_document_checks_the_calibration_of_the_predictions():
    """A grid whose effect every set of 4 seeds finds: each set predicts a replication near 1, and the truth (random
    sets of 4 of the 12 seeds) is near 1 too; the table has a row per decided verdict."""
    from src.documents.seeds_needed import calibration_section

    jobs = _grid(3.0, 12, np.random.default_rng(4))
    lines = calibration_section("50", jobs, 4, subsets=50)
    text = "\n".join(lines)
    assert text.startswith("### 50 episodes: are the predictions from 4 seeds calibrated?")
    rows = [line for line in lines if line.startswith("| claim")]
    assert rows and all(" of 3 | " in row for row in rows)
    for row in rows:
        mean, true, gap = (float(cell.split()[0]) for cell in row.strip("|").split("|")[2:5])
        assert 0 <= mean <= 1 and 0 <= true <= 1 and gap == pytest.approx(mean - true, abs=0.011)
    decided = sum(abs(float(row.strip("|").split("|")[4])) <= 0.1 for row in rows)
    assert f"Within ±0.1: {decided} of {len(rows)} verdicts." in text


@pytest.mark.parametrize(
    ("seed_sd", "margin", "alpha", "power", "seeds"),  # statsmodels 0.15's TTestPower().solve_power, rounded up
    [
        (0.02, 0.01, 0.025, 0.8, 41),
        (0.02, 0.01, 0.05, 0.95, 54),
        (0.05, 0.01, 0.05, 0.8, 199),
        (1.0, 0.5, 0.05, 0.8, 34),
    ],
)
def test_seeds_to_detect_a_margin_equal_statsmodels_power_solution(seed_sd, margin, alpha, power, seeds):
    assert stats.seeds_to_detect(seed_sd, margin, alpha, power) == seeds


@settings(max_examples=40, deadline=None)
@given(st.floats(0.001, 1.0), st.floats(0.001, 1.0), st.floats(1.1, 4.0))
def test_seeds_to_detect_fall_with_the_margin_and_rise_with_the_spread(seed_sd, margin, factor):
    n = stats.seeds_to_detect(seed_sd, margin, 0.05, 0.8)
    wider = stats.seeds_to_detect(seed_sd, margin * factor, 0.05, 0.8)
    assert n is None or (wider is not None and 2 <= wider <= n)
    assert (
        stats.seeds_to_detect(seed_sd, np.nan, 0.05, 0.8) is None and stats.seeds_to_detect(0.0, 0.1, 0.05, 0.8) is None
    )


def test_a_few_seeds_sweep_with_a_true_effect_is_no_evidence_with_the_seeds_to_find_it(tmp_path):
    """6 seeds of a real but small effect: the tests do not reject, and the report says so, without a replication
    probability (too few seeds fail to reject whatever the truth) and with the seeds that would find the margin."""
    from src.analysis.markdown import outcome_cell
    from src.analysis.report_files import write_outputs
    from src.analysis.tables import analyze, sweep_metrics

    jobs = _grid(0.3, 6, np.random.default_rng(11))
    panel = Panel.from_jobs(jobs, 0.0, 200.0)
    found = {r.verdict.key: r for r in reliability(panel, claim_2, resamples=100, curve_resamples=50)}
    key = "claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"
    r = found[key]
    assert r.outcome == NO_EVIDENCE and np.isnan(r.replication) and r.curve.empty
    assert r.needed[0.8] is not None and 6 < r.needed[0.8] <= r.needed[0.95]
    sd = float(r.verdict.seed_sd[0])
    assert r.needed[0.8] == stats.seeds_to_detect(sd, MARGINS["convergence_stability"], PRIMARY_ALPHA, 0.8)
    assert outcome_cell(r) == "no evidence at 6 seeds"
    assert found[CLAIM_2].outcome == NO_EVIDENCE and np.isnan(found[CLAIM_2].replication)
    metrics_ = sweep_metrics(list(found.values()))
    assert not any(k.startswith("replication/claim_2") for k in metrics_)
    assert any(k.startswith("seeds_to_find_margin_0.8/claim_2_s_conv") for k in metrics_)
    jobs = jobs.assign(run_id=[f"run{k}" for k in range(len(jobs))])
    write_outputs(analyze(jobs, 0.0, 200.0), jobs, tmp_path, 0.0, 200.0)
    table = pd.read_csv(tmp_path / "verdicts.csv").set_index("verdict")
    assert table.loc[key, "outcome"] == NO_EVIDENCE and pd.isna(table.loc[key, "replication"])
    text = (tmp_path / "report.md").read_text()
    assert "no evidence at 6 seeds" in text and "% )" not in text and "nan%" not in text


def test_a_difference_within_the_margin_on_many_seeds_is_equivalent_and_replicates():
    rng = np.random.default_rng(2)
    panel = Panel.from_jobs(_grid(0.0, 60, rng, noise=4.0), 0.0, 200.0)
    found = {r.verdict.key: r for r in reliability(panel, claim_2, resamples=100, curve_resamples=50)}
    r = found["claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"]
    assert r.outcome == EQUIVALENT and -0.01 < r.verdict.low[0] < r.verdict.high[0] < 0.01
    assert 0 < r.replication <= 1 and not r.curve.empty
    assert found[CLAIM_2].outcome == "not supported"  # 10 is not more stable than a size it is equivalent to


def test_the_margins_config_holds_the_codes_defaults_and_reaches_the_report(tmp_path):
    from omegaconf import OmegaConf

    from src.analysis.report_files import write_outputs
    from src.analysis.tables import analyze
    from tests.conftest import CONF

    assert OmegaConf.to_container(OmegaConf.load(CONF / "margins" / "default.yaml")) == MARGINS
    jobs = _grid(0.3, 6, np.random.default_rng(11))
    jobs = jobs.assign(run_id=[f"run{k}" for k in range(len(jobs))])
    margins = {**MARGINS, "convergence_stability": 1.0}  # wider than any CI here
    write_outputs(analyze(jobs, 0.0, 200.0), jobs, tmp_path, 0.0, 200.0, margins=margins)
    table = pd.read_csv(tmp_path / "verdicts.csv").set_index("verdict")
    row = table.loc["claim 2: s_conv, minibatch 10 vs 50 (at capacity 500, per seed)"]
    assert row["outcome"] == EQUIVALENT and row["margin"] == 1.0 and 0 <= row["replication"] <= 1


def test_no_rule_predicts_replication_within_a_tenth_at_every_effect():
    """docs/analysis.md: a prediction is made only where the sweep decided, so it is a function f of a statistic
    Z ~ N(mu, 1) seen above its threshold c. Its mean over the deciding sweeps, E[f(Z) | Z > c], should equal the
    probability that a new sweep decides too, Phi(mu - c). A linear program over every f in [0, 1] (on a grid of
    z) finds the smallest worst miss over the effects mu: about 0.12, whatever f is."""
    from scipy.optimize import linprog

    c = 2.26
    z = np.linspace(c, c + 10, 400)
    mu = np.linspace(c - 3, c + 6, 181)
    weights = scipy_stats.norm.pdf(z[None] - mu[:, None])
    weights /= weights.sum(1, keepdims=True)  # E[f(Z) | Z > c] at each mu, as a matrix on f
    truth = scipy_stats.norm.cdf(mu - c)
    gap = -np.ones((len(mu), 1))  # variables: f on the grid, then the worst miss t; |W f - truth| <= t
    found = linprog(
        np.r_[np.zeros(len(z)), 1.0],
        A_ub=np.vstack([np.hstack([weights, gap]), np.hstack([-weights, gap])]),
        b_ub=np.r_[truth, -truth],
        bounds=[(0, 1)] * len(z) + [(0, None)],
        method="highs",
    )
    assert found.status == 0 and 0.115 < found.x[-1] < 0.13
    flat = scipy_stats.norm.cdf((z - c) / np.sqrt(2))  # a new sweep's statistic ~ N(z, 2): no shrinkage
    assert np.abs(weights @ flat - truth).max() > 0.5  # runs high where few sweeps decide
