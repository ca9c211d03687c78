"""The confirmation stage's pure parts (``hydra.sweeper.confirm``): fresh seeds, ranking, the objective's CI,
which worker confirms, the confirmed winner. The end-to-end study is in tests/test_optuna.py (slow)."""

import datetime

import numpy as np
import optuna
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as scipy_stats

from hydra_plugins.ddqn_stability._confirm import Confirmed, comparison_line, confirms, trial_score, winner
from src.analysis.sequential import Plan, paired_decision
from src.analysis.study import (
    fresh_seeds,
    objective_ci,
    objective_margin,
    seed_scores,
    seeds_objective,
    top_trials,
)

# 10 episodes in [0, 10]: the end windows are one episode, so stable gain = max(0, (R_n - R_1) / 10) x s_conv
RISE = np.array([0.0] * 9 + [10.0])  # never decreases: s_conv 1, stable gain 1
HALF = np.array([0.0] * 9 + [5.0])  # stable gain 0.5
FLAT = np.zeros(10)  # stable gain 0


def test_fresh_seeds_start_after_the_largest_seed_used():
    assert fresh_seeds([0, 1, 2, 3, 4, 5, 6, 7, 8, 9], 4) == [10, 11, 12, 13]
    assert fresh_seeds([3, 0, 7], 3) == [8, 9, 10]  # the largest, not the count
    assert fresh_seeds([], 3) == [0, 1, 2]


def test_fresh_seeds_need_three():
    with pytest.raises(ValueError, match="confirm.seeds must be at least 3"):
        fresh_seeds([0], 2)


@given(st.sets(st.integers(0, 10_000), max_size=50), st.integers(3, 200))
def test_fresh_seeds_are_new_distinct_and_consecutive(used, n):
    seeds = fresh_seeds(used, n)
    assert len(set(seeds)) == n and not set(seeds) & used and seeds == list(range(seeds[0], seeds[0] + n))


def test_top_trials_best_first_ties_to_the_earlier_trial():
    scores = {0: 0.2, 1: 0.5, 2: 0.1, 3: 0.5, 4: 0.4}
    assert top_trials(scores, 3) == [1, 3, 4]
    assert top_trials(scores, 10) == [1, 3, 4, 0, 2]
    with pytest.raises(ValueError, match="top_k must be at least 1"):
        top_trials(scores, 0)


def test_objective_ci_is_a_t_interval_of_the_seeds_scores_with_diverged_seeds_at_zero():
    # seeds' stable gains 1, 0.5, 0 and a diverged seed: objective 3/4 x mean(1, 0.5, 0) = mean(1, 0.5, 0, 0)
    curves, diverged = [RISE, HALF, FLAT, RISE], [False, False, False, True]
    value, low, high = objective_ci(curves, diverged, 0.0, 10.0, {"stable_gain": 1.0})
    assert value == pytest.approx(0.375)
    assert value == pytest.approx(seeds_objective(curves, diverged, 0.0, 10.0, {"stable_gain": 1.0}))
    scores = [seeds_objective([c], [False], 0.0, 10.0, {"stable_gain": 1.0}) for c in curves[:3]] + [0.0]
    reference = scipy_stats.ttest_1samp(scores, 0.0).confidence_interval(0.95)
    assert (low, high) == pytest.approx((reference.low, reference.high))


def test_objective_ci_of_a_statistic_of_all_seeds_is_a_jackknife():
    # experiment stability of RISE, HALF, FLAT: pairs 0.95 (RISE-HALF), 0.9, 0.95 -> 0.9333; x 3/4 healthy = 0.7.
    # Leave-one-out: 2/3 x 0.95, 2/3 x 0.9, 2/3 x 0.95, 0.9333 (mean 0.7); se = sqrt(3/4 x 0.073333) = 0.234521;
    # t(0.975, 3) = 3.182446: half-width 0.746350.
    curves, diverged = [RISE, HALF, FLAT, RISE], [False, False, False, True]
    value, low, high = objective_ci(curves, diverged, 0.0, 10.0, {"experiment_stability": 1.0})
    assert value == pytest.approx(0.7)
    assert (low, high) == pytest.approx((0.7 - 0.746350, 0.7 + 0.746350), abs=1e-5)


def test_objective_ci_needs_three_seeds():
    with pytest.raises(ValueError, match="at least 3 seeds"):
        objective_ci([RISE, FLAT], [False, False], 0.0, 10.0, {"stable_gain": 1.0})


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["rise", "half", "flat"]), st.booleans()), min_size=3, max_size=8))
def test_objective_ci_holds_the_objective(seeds):
    curves = [{"rise": RISE, "half": HALF, "flat": FLAT}[name] for name, _ in seeds]
    diverged = [d for _, d in seeds]
    value, low, high = objective_ci(curves, diverged, 0.0, 10.0, {"stable_gain": 1.0})
    if all(diverged):
        assert np.isnan([value, low, high]).all()  # no objective, as for a trial that fails
    else:
        assert low <= value + 1e-12 and value <= high + 1e-12


State = optuna.trial.TrialState
DONE, RUNNING, WAITING, FAILED = State.COMPLETE, State.RUNNING, State.WAITING, State.FAIL


def trial(number: int, state: State, worker: str | None, minute: int) -> optuna.trial.FrozenTrial:
    value = 0.5 if state == State.COMPLETE else None
    told = {"told": {"worker": worker}} if worker else {}
    made = optuna.trial.create_trial(state=state, value=value, user_attrs=told)
    made.number = number
    if state.is_finished():
        made.datetime_complete = datetime.datetime(2026, 1, 1, 12, minute)
    return made


def test_the_worker_that_told_last_confirms():
    trials = [trial(0, DONE, "a", 1), trial(1, DONE, "b", 2), trial(2, DONE, "a", 3)]
    assert confirms(trials, "a") and not confirms(trials, "b")


def test_no_worker_confirms_while_a_trial_runs_or_waits():
    for other in (RUNNING, WAITING):
        trials = [trial(0, DONE, "a", 1), trial(1, other, None, 0)]
        assert not confirms(trials, "a")


def test_a_dead_workers_trials_do_not_count_and_a_worker_that_told_none_confirms_when_nothing_runs():
    # trial 1 was failed (stale heartbeat) by another worker: it carries no teller, though it ended last
    trials = [trial(0, DONE, "a", 1), trial(1, FAILED, None, 5)]
    assert confirms(trials, "a")
    assert confirms(trials, "rerun")  # told no trial: confirms, nothing runs
    assert not confirms([*trials, trial(2, RUNNING, None, 0)], "rerun")


def confirmed(number: int, rank: int, fresh: float) -> Confirmed:
    return Confirmed(number, rank, 1.0 - rank / 10, [10, 11, 12], fresh, fresh - 0.1, fresh + 0.1, "run", False)


def test_the_confirmed_winner_is_the_best_on_fresh_seeds():
    results = [confirmed(4, 1, 0.3), confirmed(7, 2, 0.6), confirmed(1, 3, 0.6), confirmed(2, 4, float("nan"))]
    assert winner(results).trial == 7  # the tie at 0.6 goes to the better study rank
    assert winner([confirmed(2, 1, float("nan"))]) is None


def test_a_trials_score_is_its_value_or_the_mean_of_its_values():
    assert trial_score(optuna.trial.create_trial(value=0.25)) == 0.25
    assert trial_score(optuna.trial.create_trial(values=[0.2, 0.4, 0.9])) == pytest.approx(0.5)


AUTO = {"seeds": "auto", "top_k": 2}


@pytest.mark.parametrize(
    ("confirm", "sweeper", "message"),
    [
        ({"top_k": 0}, {}, "top_k must be at least 1"),
        ({"seeds": 2}, {}, "seeds must be at least 3"),
        ({"seeds": "many"}, {}, "seeds must be a number or auto"),
        ({"seeds": "auto", "top_k": 1}, {}, "top_k must be >= 2"),
        (AUTO, {"weights": {"experiment_stability": 1.0}}, "without experiment_stability"),
        (AUTO, {"mode": "multi"}, "needs mode=scalar"),
        (AUTO | {"auto": {"batch": 3, "cap": 10}}, {}, "confirm.auto: batch must be >= 2 and divide cap"),
        (AUTO | {"auto": {"batch": 2, "cap": 10}}, {}, "batch must be at least 3"),
        (AUTO | {"auto": {"margin": 0.0}}, {}, "margin must be > 0"),
        (AUTO, {"weights": {"learnings": 1.0}}, "no default margin for"),
    ],
)
def test_bad_confirm_settings_fail_when_the_sweeper_is_made(tmp_path, confirm, sweeper, message):
    from hydra_plugins.ddqn_stability._optuna import OptunaStudySweeper
    from hydra_plugins.ddqn_stability.optuna_sweeper import AutoConfirmConf, ConfirmConf, OptunaSweeperConf

    def conf(enabled: bool) -> OptunaSweeperConf:
        auto = AutoConfirmConf(**confirm.get("auto", {}))
        made = ConfirmConf(enabled=enabled, **{k: v for k, v in confirm.items() if k != "auto"}, auto=auto)
        return OptunaSweeperConf(storage=f"sqlite:///{tmp_path / 'optuna.db'}", confirm=made, **sweeper)

    with pytest.raises(ValueError, match=message):
        OptunaStudySweeper(conf(enabled=True))
    assert not list(tmp_path.iterdir())  # no storage made
    OptunaStudySweeper(conf(enabled=False))  # off: not checked


def test_seed_scores_are_each_seeds_objective_with_diverged_seeds_at_zero():
    scores = seed_scores([RISE, HALF, FLAT], [False, False, True], 0.0, 10.0, {"stable_gain": 1.0})
    np.testing.assert_allclose(scores, [1.0, 0.5, 0.0])
    assert seed_scores([RISE, HALF], [False, False], 0.0, 10.0, {"experiment_stability": 1.0}) is None


def test_the_objectives_margin_weighs_its_metrics_margins():
    margins = {"stable_gain": 0.05, "convergence_stability": 0.01}
    assert objective_margin({"stable_gain": 1.0}, margins) == pytest.approx(0.05)
    assert objective_margin({"stable_gain": 3.0, "convergence_stability": 1.0}, margins) == pytest.approx(0.04)
    with pytest.raises(ValueError, match="no default margin for \\['learnings'\\]"):
        objective_margin({"learnings": 1.0}, margins)


def test_the_comparison_in_words():
    decided = paired_decision("x", np.linspace(0.9, 1.1, 5), Plan(batch=5, cap=20), 0.05)
    line = comparison_line(decided, 5)
    assert line.startswith("winner - runner-up on the fresh seeds +1.0000 [") and "pocock" in line
    assert line.endswith("the study's winner is better at 5 fresh seeds")
    assert comparison_line(None, 5).endswith("not compared (a job failed)")
