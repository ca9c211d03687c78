"""The paper's metrics against its own numbers, hand-computed cases and properties."""

from itertools import combinations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from src.metrics import (
    clip_to_bounds,
    convergence_stability,
    diverged_episode,
    experiment_stability,
    learnings,
    max_instability,
    pairwise_experiment_stability,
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
