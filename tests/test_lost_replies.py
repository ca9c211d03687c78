"""A store call whose reply is lost after the store applied it is retried: the retry must find the first call's
result, not fail on it or apply it twice."""

from types import SimpleNamespace

import optuna
import pytest

from hydra_plugins.ddqn_stability._optuna import OptunaStudySweeper


def _sweeper() -> OptunaStudySweeper:
    return OptunaStudySweeper(
        SimpleNamespace(seeds_per_trial=2, storage="sqlite:///unused.db", confirm=SimpleNamespace(enabled=False))
    )


def _losing_the_first_reply(study: optuna.Study, monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Make the study's first tell apply, then raise what psycopg raises when the server restarts mid-reply."""
    calls, tell = [], study.tell

    def lossy(*args, **kwargs):
        calls.append("tell")
        result = tell(*args, **kwargs)
        if len(calls) == 1:
            raise ConnectionError("server closed the connection unexpectedly")
        return result

    monkeypatch.setattr(study, "tell", lossy)
    return calls


@pytest.mark.parametrize("state", [None, optuna.trial.TrialState.FAIL, optuna.trial.TrialState.PRUNED])
def test_a_tell_retried_after_its_reply_was_lost_stores_the_outcome_once(tmp_path, monkeypatch, state):
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'study.db'}", directions=["maximize", "minimize"])
    trial = study.ask()
    calls = _losing_the_first_reply(study, monkeypatch)
    values = [0.5, 0.25] if state is None else None
    assert _sweeper()._tell(study, trial, values, state=state)
    (stored,) = study.get_trials()
    assert len(calls) == 2  # retried, and the retry found the first tell's outcome
    assert stored.state == (state or optuna.trial.TrialState.COMPLETE)
    assert stored.values == values


def test_a_trial_failed_as_stale_meanwhile_keeps_its_fail_and_the_tell_reports_it(tmp_path):
    """Another worker failed the trial (its heartbeat lapsed while this one could not reach the database): the late
    tell returns False, so that this worker drops its result instead of crashing or overwriting the FAIL."""
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'study.db'}")
    trial = study.ask()
    study.tell(trial.number, state=optuna.trial.TrialState.FAIL)  # what the stale-trial check does
    assert not _sweeper()._tell(study, trial, [1.0])
    assert study.get_trials()[0].state == optuna.trial.TrialState.FAIL


def test_a_trial_that_holds_another_outcome_is_an_error(tmp_path):
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'study.db'}")
    trial = study.ask()
    study.tell(trial, 2.0)
    with pytest.raises(RuntimeError, match="holds another outcome"):
        _sweeper()._tell(study, trial, [1.0])
