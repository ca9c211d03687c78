"""The paper's metrics against its own numbers, hand-computed cases and properties."""

from itertools import combinations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.stats import scoreatpercentile

from src.analysis.metrics import (
    clip_to_bounds,
    convergence_stability,
    curve_range,
    cvar,
    cvar_across_runs,
    dispersion_across_runs,
    dispersion_across_runs_leave_one_out,
    dispersion_across_time,
    dispersion_across_time_windows,
    diverged_episode,
    drawdown_risk,
    experiment_stability,
    experiment_stability_leave_one_out,
    iqr,
    iqr_leave_one_out,
    learnings,
    lowpass_filter,
    max_drawdown,
    max_instability,
    net_gain,
    pairwise_experiment_stability,
    progress_retention,
    risk_across_runs,
    short_term_risk,
    stable_gain,
)


def curve_with_decreases(total: float, n: int = 50) -> np.ndarray:
    """A curve in [0, 200] whose decreases sum to ``total`` (falls of 97 from 150, then back up)."""
    curve = np.full(n, 150.0)
    remaining, k = total, 1
    while remaining > 0:
        fall = min(97.0, remaining)
        curve[k] = 150.0 - fall
        remaining -= fall
        k += 2
    return curve


def test_paper_convergence_example():
    # Section 4.1: n = 50, R in [0, 200], i_actual = 485 -> i_max = 5000, s_conv = 0.903.
    assert max_instability(50, 0, 200) == 5000
    assert convergence_stability(curve_with_decreases(485), 0, 200) == pytest.approx(0.903)


def test_paper_experiment_examples():
    # Section 4.2: pair distances 1213 and 754 over 50 episodes give 0.8787 and 0.9246.
    base = np.full(50, 100.0)
    for distance, expected in [(1213, 0.8787), (754, 0.9246)]:
        other = base.copy()
        other[: int(distance // 50)] += 50
        other[int(distance // 50)] += distance - 50 * int(distance // 50)
        assert np.abs(base - other).sum() == pytest.approx(distance)
        assert experiment_stability([base, other], 0, 200) == pytest.approx(expected, abs=5e-5)


def test_hand_computed_small_curve():
    # decreases 5 + 3 = 8, increases 4 + 6 = 10, i_max = floor(5/2) * 10 = 20
    curve = [1, 5, 0, 6, 3]
    assert convergence_stability(curve, 0, 10) == pytest.approx(1 - 8 / 20)
    assert learnings(curve, 0, 10) == pytest.approx(10 / 20)


def test_hand_computed_three_runs():
    runs = [[0, 10], [10, 10], [5, 0]]
    # pairs (0,1): 10, (0,2): 15, (1,2): 15; d_max = 2 * 10
    expected = [1 - 10 / 20, 1 - 15 / 20, 1 - 15 / 20]
    np.testing.assert_allclose(pairwise_experiment_stability(runs, 0, 10), expected)
    assert experiment_stability(runs, 0, 10) == pytest.approx(np.mean(expected))


def test_edges():
    assert convergence_stability(np.arange(50.0), 0, 200) == 1.0
    assert convergence_stability([200.0, 0.0] * 25, 0, 200) == 0.0
    assert experiment_stability([[3.0, 7.0, 1.0]] * 4, 0, 10) == 1.0
    assert experiment_stability([[0.0] * 5, [10.0] * 5], 0, 10) == 0.0


def test_learnings_identity():
    curve = np.array([10.0, 40, 20, 90, 60, 200])
    i_max = max_instability(len(curve), 0, 200)
    assert learnings(curve, 0, 200) - (1 - convergence_stability(curve, 0, 200)) == pytest.approx(
        (curve[-1] - curve[0]) / i_max
    )


curves_2d = st.integers(2, 6).flatmap(
    lambda m: st.integers(2, 30).flatmap(
        lambda n: arrays(np.float64, (m, n), elements=st.floats(0, 200, allow_nan=False))
    )
)


@given(curves_2d, st.floats(-1e4, 1e4, allow_nan=False))
def test_properties(curves, shift):
    curve = curves[0]
    values = [convergence_stability(curve, 0, 200), learnings(curve, 0, 200), experiment_stability(curves, 0, 200)]
    assert all(-1e-12 <= v <= 1 + 1e-12 for v in values)
    shifted = [
        convergence_stability(curve + shift, shift, 200 + shift),
        learnings(curve + shift, shift, 200 + shift),
        experiment_stability(curves + shift, shift, 200 + shift),
    ]
    np.testing.assert_allclose(shifted, values, atol=1e-9)
    i_max = max_instability(len(curve), 0, 200)
    assert values[1] - (1 - values[0]) == pytest.approx((curve[-1] - curve[0]) / i_max, abs=1e-9)


@given(curves_2d)
def test_pairs_are_eq_9_for_each_pair_in_combinations_order(curves):
    d_max = curves.shape[1] * 200
    by_pair = [1 - np.abs(curves[k] - curves[j]).sum() / d_max for k, j in combinations(range(len(curves)), 2)]
    np.testing.assert_allclose(pairwise_experiment_stability(curves, 0, 200), by_pair, atol=1e-12)


def test_leave_one_out_by_hand():
    runs = [[0, 10], [10, 10], [5, 0]]  # pairs (0,1) 0.5, (0,2) 0.25, (1,2) 0.25: without run k, the other pair
    np.testing.assert_allclose(experiment_stability_leave_one_out(runs, 0, 10), [0.25, 0.25, 0.5])
    with pytest.raises(ValueError, match="at least 3 runs"):
        experiment_stability_leave_one_out(runs[:2], 0, 10)


@given(st.integers(3, 7).flatmap(lambda m: arrays(np.float64, (m, 4), elements=st.floats(0, 200))))
def test_leave_one_out_is_eqs_7_9_without_each_run(curves):
    direct = [experiment_stability(np.delete(curves, k, axis=0), 0, 200) for k in range(len(curves))]
    np.testing.assert_allclose(experiment_stability_leave_one_out(curves, 0, 200), direct, atol=1e-12)


def test_iqr_leave_one_out_by_hand():
    # three values left: the quartiles halfway between neighbours. Without 0: [1, 2, 10] -> 6 - 1.5; without 1:
    # [0, 2, 10] -> 6 - 1; without 2: [0, 1, 10] -> 5.5 - 0.5; without 10: [0, 1, 2] -> 1.5 - 0.5
    values = np.array([[0.0], [1.0], [2.0], [10.0]])
    np.testing.assert_allclose(iqr_leave_one_out(values)[:, 0], [4.5, 5.0, 5.0, 1.0])
    with pytest.raises(ValueError, match="at least 3 rows"):
        iqr_leave_one_out(values[:2])


@given(st.integers(3, 9).flatmap(lambda m: arrays(np.float64, (m, 3), elements=st.integers(0, 4).map(float))))
def test_iqr_leave_one_out_is_the_iqr_without_each_row(values):
    """Ties included (values from 5 levels): leaving out any of tied values leaves the same sorted rest."""
    direct = [iqr(np.delete(values, k, axis=0), axis=0) for k in range(len(values))]
    np.testing.assert_allclose(iqr_leave_one_out(values), direct, atol=1e-12)
    by_run = [dispersion_across_runs(np.delete(values, k, axis=0), 0, 4).mean() for k in range(len(values))]
    np.testing.assert_allclose(dispersion_across_runs_leave_one_out(values, 0, 4), by_run, atol=1e-12)


def test_diverged_episode_by_hand():
    assert diverged_episode([0.1, 0.2, 0.3], [1.0, 2.0, 3.0]) == 0
    assert diverged_episode([0.1, np.inf, np.nan], [1.0, 2.0, 3.0]) == 2
    assert diverged_episode([0.1, 0.2, 0.3], [np.nan, 2.0, 3.0]) == 1


@given(arrays(np.float64, st.integers(1, 30), elements=st.floats(allow_nan=True, allow_infinity=True)))
def test_diverged_episode_is_the_first_non_finite_one(loss):
    k = diverged_episode(loss, np.zeros_like(loss))
    finite = np.isfinite(loss)
    assert (k == 0) == finite.all()
    if k:
        assert not finite[k - 1] and finite[: k - 1].all()


def test_clip_to_bounds_by_hand():
    clipped, outside = clip_to_bounds([-5.0, 0.0, 150.0, 250.0], 0, 200)
    np.testing.assert_array_equal(clipped, [0.0, 0.0, 150.0, 200.0])
    assert outside == 2
    with pytest.raises(ValueError, match="NaN"):
        clip_to_bounds([1.0, np.nan], 0, 200)


@given(arrays(np.float64, st.integers(2, 40), elements=st.floats(-1e4, 1e4, allow_nan=False)))
def test_clipped_returns_lie_within_and_in_bounds_ones_are_unchanged(returns):
    clipped, outside = clip_to_bounds(returns, 0, 200)
    inside = (returns >= 0) & (returns <= 200)
    assert clipped.min() >= 0 and clipped.max() <= 200 and outside == int((~inside).sum())
    np.testing.assert_array_equal(clipped[inside], returns[inside])
    assert 0 <= convergence_stability(clipped, 0, 200) <= 1


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: convergence_stability([1.0, np.nan, 3.0], 0, 200), "NaN or inf"),
        (lambda: learnings([1.0, np.inf], 0, 200), "NaN or inf"),
        (lambda: convergence_stability([5.0], 0, 200), "at least 2 episodes"),
        (lambda: convergence_stability([[1.0, 2.0]], 0, 200), "one curve"),
        (lambda: experiment_stability([[1.0, 2.0], [1.0]], 0, 200), "ragged"),
        (lambda: experiment_stability([[1.0, 2.0]], 0, 200), "at least 2 runs"),
        (lambda: experiment_stability([1.0, 2.0], 0, 200), "several curves"),
        (lambda: convergence_stability([1.0, 300.0], 0, 200), r"must lie in \[r_min, r_max\]"),
        (lambda: convergence_stability([1.0, 2.0], 200, 0), "r_min < r_max"),
    ],
)
def test_bad_input(call, message):
    with pytest.raises(ValueError, match=message):
        call()


# Chan et al.'s reliability metrics against google-research/rl-reliability-metrics: its own test
# cases (rl_reliability_metrics/metrics/metric_utils_test.py and metrics_online_test.py), where
# they apply to per-episode curves (timepoints 1..n, evenly spaced), then ties and plateaus by hand.

REF_SEQ = np.array([-1, 2, 3.5, 5, 2, 1, 1.5, 3, 1.5, 6, 2])  # metric_utils_test's sequence


@pytest.mark.parametrize("tail, alpha, expected", [("lower", 0.3, 0.75), ("upper", 0.1, 5.5)])
def test_cvar_reference(tail, alpha, expected):
    # metric_utils_test.testComputeCVaR
    assert cvar(REF_SEQ, alpha, tail) == expected


def test_drawdowns_reference():
    # metric_utils_test.testComputeDrawdown: the drawdowns are [0, 0, 0, 0, 3, 4, 3.5, 2, 3.5, 0, 4]
    assert max_drawdown(REF_SEQ, -1, 6) == 4
    # their 70th percentile is 3.5: the upper tail is 3.5, 3.5, 4, 4; their median is 2: the lower
    # tail is the five zeros and the 2
    assert drawdown_risk(REF_SEQ, -1, 6, alpha=0.3) == 3.75
    assert drawdown_risk(REF_SEQ, -1, 6, alpha=0.5, tail="lower") == pytest.approx(2 / 6)


def test_curve_range_reference():
    # metric_utils_test.testCurveRange
    assert curve_range([4, 5, 6]) == pytest.approx(1.9)
    np.testing.assert_allclose(curve_range([[4, 5, 6, 6], [-1, 4, 2.3, 0]]), [2, 4.745])


def test_lowpass_filter_reference():
    # metric_utils_test.testAcrossRunsPreprocess, lowpass_thresh 0.5 (of Nyquist) = 0.25 cycles/episode:
    # curve [4, 5, 6, 7] at timepoints 1..4 and [-1, 4, 2.3, 0] at 3, 6, 8, 9, both at eval point 3
    assert lowpass_filter([4, 5, 6, 7], 0.25)[2] == pytest.approx(6.22790854, rel=1e-7)
    assert lowpass_filter([-1, 4, 2.3, 0], 0.25)[0] == pytest.approx(-0.82210584, rel=1e-7)


@pytest.mark.parametrize(
    "curves, mean_normalize, baseline, expected",
    [
        ([[1, 2, 3, 4]], False, None, [0]),
        ([[1, 2, 3, 4]], True, 0.5, [0]),
        ([[-1, -2, -3, -4, -5], [1, 3, 2, 1.2]], False, None, [4, 1.8]),
        ([[5, 5, 3, 6, 5]], False, None, [2]),
        ([[100, 150, 90, 120, 80, 200]], False, None, [70]),
        ([[100, 150, 90, 120, 80, 200]], True, 10, [0.61764706]),
    ],
)
def test_max_drawdown_reference(curves, mean_normalize, baseline, expected):
    # metrics_online_test.testCorrectMaxDrawdown
    values = [max_drawdown(c, -5, 200, baseline=baseline, mean_normalize=mean_normalize) for c in curves]
    np.testing.assert_allclose(values, expected, rtol=1e-7)


# metrics_online_test.testCorrectCVaR's second curve, [0.3, 0.1, -0.5, 1] at timepoints 0..3 (its
# first, at 1, 2, 4, 5, is unevenly spaced; only its drawdowns, which ignore timepoints, apply here)
CVAR_CURVES = [[1, 2, 3, 4], [0.3, 0.1, -0.5, 1]]


@pytest.mark.parametrize(
    "alpha, baseline, expected", [(0.51, None, -0.4), (0.49, 1, -0.6), (0.51, 2, -0.2), (0.49, 2, -0.3)]
)
def test_short_term_risk_reference(alpha, baseline, expected):
    # metrics_online_test.testCorrectCVaR, LowerCVaROnDiffs
    assert short_term_risk(CVAR_CURVES[1], -1, 4, alpha, baseline=baseline) == pytest.approx(expected)


@pytest.mark.parametrize(
    "tail, alpha, baseline, expected",
    [
        ("lower", 0.51, None, [0, 0]),
        ("lower", 0.49, 2, [0, 0]),
        ("upper", 0.25, None, [0, 0.8]),
        ("upper", 0.49, 2, [0, 0.25]),
    ],
)
def test_drawdown_risk_reference(tail, alpha, baseline, expected):
    # metrics_online_test.testCorrectCVaR, LowerCVaROnDrawdown and UpperCVaROnDrawdown
    values = [drawdown_risk(c, -1, 4, alpha, tail=tail, baseline=baseline) for c in CVAR_CURVES]
    np.testing.assert_allclose(values, expected, atol=1e-12)


@pytest.mark.parametrize("alpha, baseline, expected", [(0.51, None, [0.1, -0.5]), (0.49, 2, [0.05, -0.25])])
def test_cvar_across_runs_reference(alpha, baseline, expected):
    # metrics_online_test.testCorrectCVaR, LowerCVaROnAcross: the curves' common timepoints are 1 and 2,
    # where the first curve is 1, 2 and the second 0.1, -0.5
    runs = [[1, 2], [0.1, -0.5]]
    np.testing.assert_allclose(cvar_across_runs(runs, -1, 4, alpha, baseline=baseline), expected)
    assert risk_across_runs(runs, -1, 4, alpha, baseline=baseline) == pytest.approx(expected[-1])


def test_lower_cvar_on_raw_reference():
    # metrics_online_test.testCorrectCVaR, LowerCVaROnRaw: cvar of the curves, raw and over their curve range
    assert [cvar(c, 0.51) for c in CVAR_CURVES] == pytest.approx([1.5, -0.2])
    assert [cvar(np.divide(c, curve_range(c)), 0.49) for c in CVAR_CURVES] == pytest.approx([1.5 / 2.85, -0.2 / 0.595])


# metrics_online_test's across-run curves, [1, 1, 1] at timepoints -1..1 and [2, 3, 4, 5] at -1..2,
# evaluated at timepoints 0 and 1 (episodes 2 and 3 here); the constant first curve is extended to
# timepoint 2 (its curve range stays 0 and it stays constant through the filter)
ACROSS = [[1, 1, 1, 1], [2, 3, 4, 5]]


@pytest.mark.parametrize("baseline, expected", [(None, [1, 1.5]), (2, [0.5, 0.75])])
def test_dispersion_across_runs_reference(baseline, expected):
    # metrics_online_test.testCorrectIqrAcrossRuns
    np.testing.assert_allclose(dispersion_across_runs(ACROSS, 0, 10, baseline=baseline)[1:3], expected)


@pytest.mark.parametrize(
    "low_pass, baseline, expected_std",
    [
        (None, "curve_range", [1.414213562 / 1.425, 2.121320343 / 1.425]),
        (0.25, 0.5, [2.9954294688643497, 4.564952035367936]),  # lowpass_thresh 0.5
    ],
)
def test_dispersion_across_runs_filtered_reference(low_pass, baseline, expected_std):
    # metrics_online_test.testCorrectStddevAcrossRuns: for two runs the IQR is std (ddof 1) / sqrt(2)
    values = dispersion_across_runs(ACROSS, 0, 10, low_pass, baseline=baseline)[1:3]
    np.testing.assert_allclose(values, np.array(expected_std) / np.sqrt(2), rtol=1e-7)


@pytest.mark.parametrize(
    "window, eval_points, baseline, expected",
    [(2, [3], None, 0.25), (2, [3], 0.5, 0.5), (None, None, None, 0.25), (None, None, 2, 0.125)],
)
def test_dispersion_across_time_reference(window, eval_points, baseline, expected):
    # metrics_online_test.testCorrectIqrWithinRuns, adapted to even spacing: its third curve has the
    # differences (delta_R / delta_t) -0.5, -1, -1, as has [5, 4.5, 3.5, 2.5]; its window of 3 at
    # timepoint 9 holds the first two, as does a window of 2 at episode 3. The other curves are linear: 0.
    for curve, value in [([1, 1, 1], 0), ([2, 3, 4, 5], 0), ([5, 4.5, 3.5, 2.5], expected)]:
        windows = dispersion_across_time_windows(curve, 0, 10, window, eval_points=eval_points, baseline=baseline)
        np.testing.assert_allclose(windows, [value])


# A CartPole-like run: learns, holds 200, drops once to 150. Differences 30 150 0 0 0 -50 50 0 0 0.
PLATEAU = [20, 50, 200, 200, 200, 200, 150, 200, 200, 200, 200]


def test_cvar_keeps_ties():
    # the 20th percentile of [0, 0, 0, 0, 1] is 0: the tail is all four zeros
    assert cvar([0, 0, 0, 0, 1], 0.2) == 0
    assert cvar([1, 1, 1, 0], 0.25, "upper") == 1
    # the differences' 20th percentile lies between two zeros: the tail is -50 and all six zeros
    # (the worst ceil(0.2 * 10) = 2 differences would give -25)
    assert short_term_risk(PLATEAU, 0, 200, alpha=0.2) == pytest.approx(-50 / 7)
    assert short_term_risk(PLATEAU, 0, 200, alpha=0.05) == -50  # 5th percentile -27.5: only -50


def test_cvar_of_a_plateau_is_the_plateau():
    # the reference's scoreatpercentile rounds the 5th percentile of eight 200s to just below 200, so its
    # compute_cvar keeps no value and gives nan; numpy's percentile is 200 exactly
    solved = np.full(8, 200.0)
    assert scoreatpercentile(solved, 5) < 200
    assert cvar(solved, 0.05) == 200
    assert risk_across_runs(np.tile([10.0, 200.0], (8, 1)), 0, 200) == 200


def test_drawdowns_on_a_plateau():
    # drawdowns: ten zeros and one 50
    assert max_drawdown(PLATEAU, 0, 200) == 50
    assert drawdown_risk(PLATEAU, 0, 200, alpha=0.05) == 50  # 95th percentile 25: only the 50
    assert drawdown_risk(PLATEAU, 0, 200, alpha=0.2) == pytest.approx(50 / 11)  # 80th percentile 0: all
    assert drawdown_risk(PLATEAU, 0, 200, alpha=0.5, tail="lower") == 0  # the reference config's tail


def test_dispersion_across_time_on_a_plateau():
    # IQRs of the sliding windows of 3 differences, e.g. [30, 150, 0] -> 90 - 15, [0, 0, 0] -> 0
    windows = [75, 75, 0, 25, 50, 50, 25, 0]
    np.testing.assert_allclose(dispersion_across_time_windows(PLATEAU, 0, 200, 3), windows)
    assert dispersion_across_time(PLATEAU, 0, 200, window=3) == pytest.approx(np.mean(windows))
    # the whole run: quartiles 0 and 0 + 0.75 * 30
    assert dispersion_across_time(PLATEAU, 0, 200, window=None) == pytest.approx(22.5)
    # eval points 2, 4 and 11: a window cut at the start holds only the difference at episode 2
    np.testing.assert_allclose(dispersion_across_time_windows(PLATEAU, 0, 200, 3, eval_points=[2, 4, 11]), [0, 75, 0])


def test_across_runs_with_ties():
    finals = [[0, 200], [0, 200], [0, 200], [0, 150]]
    assert risk_across_runs(finals, 0, 200, alpha=0.5) == 187.5  # median 200: every run (worst 2: 175)
    assert risk_across_runs(finals, 0, 200, alpha=0.05) == 150
    np.testing.assert_allclose(dispersion_across_runs(np.full((4, 5), 200.0), 0, 200), 0)
    np.testing.assert_allclose(cvar_across_runs(np.full((4, 5), 200.0), 0, 200, tail="upper"), 200)


int_curves = st.integers(2, 6).flatmap(
    lambda m: st.integers(4, 30).flatmap(lambda n: arrays(np.float64, (m, n), elements=st.integers(0, 200)))
)


@given(arrays(np.float64, st.integers(1, 40), elements=st.integers(-200, 200)), st.sampled_from([0.05, 0.1, 0.25, 0.5]))
def test_cvar_properties(values, alpha):
    lower, upper = cvar(values, alpha), cvar(values, alpha, "upper")
    assert values.min() <= lower <= values.mean() + 1e-9 and values.mean() - 1e-9 <= upper <= values.max()
    assert upper == pytest.approx(-cvar(-values, alpha))
    assert cvar(values, 1.0) == pytest.approx(values.mean())
    assert cvar(3 * values[::-1] + 7, alpha) == pytest.approx(3 * lower + 7)


@given(int_curves, st.integers(-1000, 1000))
def test_reliability_properties(curves, shift):
    curve, n = curves[0], curves.shape[1]
    # shifting returns and bounds together leaves the dispersions, differences and drawdowns unchanged
    for metric in (short_term_risk, max_drawdown, drawdown_risk, lambda *a: dispersion_across_time(*a, window=3)):
        assert metric(curve + shift, shift, 200 + shift) == pytest.approx(metric(curve, 0, 200), abs=1e-9)
    np.testing.assert_allclose(
        dispersion_across_runs(curves + shift, shift, 200 + shift), dispersion_across_runs(curves, 0, 200)
    )
    assert risk_across_runs(curves + shift, shift, 200 + shift) == pytest.approx(
        risk_across_runs(curves, 0, 200) + shift
    )
    # the order of the runs does not matter
    np.testing.assert_allclose(cvar_across_runs(curves[::-1], 0, 200), cvar_across_runs(curves, 0, 200))
    # the default eval points are every full window
    np.testing.assert_allclose(
        dispersion_across_time_windows(curve, 0, 200, 3),
        dispersion_across_time_windows(curve, 0, 200, 3, eval_points=range(4, n + 1)),
    )
    # below alpha = 1 / n the tails are the extremes
    assert drawdown_risk(curve, 0, 200, alpha=0.5 / n) == max_drawdown(curve, 0, 200)
    assert short_term_risk(curve, 0, 200, alpha=0.5 / n) == np.diff(curve).min()
    assert (
        0 <= drawdown_risk(curve, 0, 200, tail="lower") <= drawdown_risk(curve, 0, 200) <= max_drawdown(curve, 0, 200)
    )


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: cvar([1.0, 2.0], 0.0), "alpha"),
        (lambda: cvar([1.0, 2.0], 0.1, "middle"), "tail"),
        (lambda: cvar([], 0.1), "at least one"),
        (lambda: dispersion_across_time(PLATEAU, 0, 200, window=0), "window"),
        (lambda: dispersion_across_time(PLATEAU, 0, 200, window=11), "window"),
        (lambda: dispersion_across_time_windows(PLATEAU, 0, 200, 1, eval_points=[1]), "holds no difference"),
        (lambda: short_term_risk(PLATEAU, 0, 200, baseline="iqr"), "baseline"),
        (lambda: short_term_risk(PLATEAU, 0, 200, baseline=0), "non-zero"),
        (lambda: lowpass_filter(PLATEAU, 0.5), "low_pass"),
        (lambda: risk_across_runs([PLATEAU, PLATEAU], 0, 200, last=12), "last"),
    ],
)
def test_reliability_bad_input(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_learning_aware_metrics_by_hand():
    curve = [10.0, 30, 20, 40, 50, 45, 60, 70, 65, 80]  # 10 episodes: the ends are single episodes
    assert net_gain(curve, 0, 200) == pytest.approx(70 / 200)
    # decreases 10 + 5 + 5 = 20 of i_max = 5 x 200: s_conv = 0.98
    assert stable_gain(curve, 0, 200) == pytest.approx(0.35 * 0.98)
    # rises 20 + 20 + 10 + 15 + 10 + 15 = 90, of which the curve keeps 70
    assert progress_retention(curve, 0, 200) == pytest.approx(70 / 90)
    twenty = [10.0, 20] + [30.0] * 16 + [50, 70]  # k = 2 episodes at each end: (60 - 15) / 200
    assert net_gain(twenty, 0, 200) == pytest.approx(45 / 200)
    assert stable_gain([200.0] * 8, 0, 200) == 0 == progress_retention([200.0] * 8, 0, 200)  # flat: no credit
    assert stable_gain([200.0, 150, 100, 50], 0, 200) == 0 and progress_retention([0.0, 200, 0], 0, 200) == 0
    assert stable_gain(np.linspace(0, 200, 30), 0, 200) == pytest.approx(1 - 2 / 29)  # ends: 3 episodes each
    assert progress_retention([200.0, 150, 100, 50], 0, 200) == -1


def test_learning_aware_metrics_do_not_reward_random_play():
    """Noise around a flat level scores near 0 on both, a noisy climb clearly above."""
    rng = np.random.default_rng(0)
    flat = [np.clip(rng.normal(22, 10, 50), 8, 200) for _ in range(20)]
    climb = [np.clip(np.linspace(22, 150, 50) + rng.normal(0, 20, 50), 8, 200) for _ in range(20)]
    for metric in (stable_gain, progress_retention):
        flat_scores = [metric(c, 0, 200) for c in flat]
        climb_scores = [metric(c, 0, 200) for c in climb]
        assert abs(np.mean(flat_scores)) < 0.05 and min(climb_scores) > max(flat_scores)
    assert np.mean([convergence_stability(c, 0, 200) for c in flat]) > 0.9  # what s_conv alone says of them


@given(arrays(np.float64, st.integers(2, 60), elements=st.floats(0, 200, allow_nan=False)))
def test_learning_aware_metrics_properties(curve):
    assert 0 <= stable_gain(curve, 0, 200) <= 1 + 1e-12
    assert -1 - 1e-12 <= progress_retention(curve, 0, 200) <= 1 + 1e-12
    assert stable_gain(curve, 0, 200) <= max(0.0, net_gain(curve, 0, 200)) + 1e-12
    steps = np.diff(curve)
    rises, falls = steps[steps > 0].sum(), -steps[steps < 0].sum()
    if len(curve) < 20 and rises >= falls and rises > 1e-9:  # single-episode ends: 1 - i_actual / l_actual
        assert progress_retention(curve, 0, 200) == pytest.approx(1 - falls / rises, abs=1e-9)
    # the same curve in other units scores the same
    assert stable_gain(curve * 2 - 100, -100, 300) == pytest.approx(stable_gain(curve, 0, 200), abs=1e-9)


@given(arrays(np.float64, st.tuples(st.integers(1, 8), st.integers(1, 30)), elements=st.floats(-1e4, 1e4)))
def test_iqr_is_scipys(values):
    from scipy.stats import iqr as scipy_iqr

    from src.analysis.metrics import iqr

    np.testing.assert_allclose(iqr(values, axis=1), scipy_iqr(values, axis=1), rtol=1e-12, atol=1e-9)
    assert iqr(values) == pytest.approx(scipy_iqr(values), abs=1e-9)
