"""Optuna's database storage as the sweeper's workers use it: every call waits out a database restart (``retry``),
and a call retried after its reply was lost finds what its first attempt stored instead of storing it twice.

Optuna's private API is touched here alone. A study wraps its storage in ``_CachedStorage``, which calls private
methods of its backend (``_create_new_trial``, ``_set_trial_param``, ``_get_trials``, ...).
tests/test_lost_replies.py fails if it calls a backend method that is not retried here."""

import functools
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import optuna

from src.tracking.retries import retry

ASK_KEY = "ddqn_stability:ask"  # a trial's system attr: the key of the ask that made it
ASK_DUPLICATE = "ddqn_stability:duplicate_of"  # a trial a retried create made twice: the number of the one kept
T = TypeVar("T")
_RDB = optuna.storages.RDBStorage
# Each method that ``_CachedStorage``, Optuna's study and heartbeat code, or the sweeper call on the storage.
RETRIED = (
    "create_new_study", "delete_study", "get_all_studies", "get_study_directions", "get_study_id_from_name",
    "get_study_name_from_id", "get_study_system_attrs", "get_study_user_attrs", "set_study_system_attr",
    "set_study_user_attr", "get_trial", "get_all_trials", "_get_trials", "get_best_trial", "_get_best_trial_id",
    "get_trial_id_from_study_id_trial_number", "get_trial_params", "get_trial_user_attrs", "get_trial_system_attrs",
    "set_trial_state_values", "set_trial_intermediate_value", "set_trial_user_attr", "set_trial_system_attr",
    "get_n_trials", "record_heartbeat", "_get_stale_trial_ids",
)  # fmt: skip
_inside = threading.local()  # this thread is in a retried call: the calls it makes are covered by its retry


def _retried(call: Callable[[], T]) -> T:
    """``call`` retried, unless this thread is already inside a retried call (whose retry repeats this one)."""
    if getattr(_inside, "active", False):
        return call()
    _inside.active = True
    try:
        return retry(call)
    finally:
        _inside.active = False


def _retrying(name: str) -> Callable[..., Any]:
    @functools.wraps(getattr(_RDB, name))
    def call(self: _RDB, *args: Any, **kwargs: Any) -> Any:
        return _retried(lambda: getattr(_RDB, name)(self, *args, **kwargs))

    return call


class StudyStorage(_RDB):
    """Optuna's database storage whose calls wait out a restart and happen once.

    - Reads, attrs, heartbeats and intermediate values are retried as they are: storing them again changes nothing.
    - A tell retried after a lost reply raises Optuna's ``UpdateFinishedTrialError``: the sweeper's tell then reads
      the stored outcome (``OptunaStudySweeper._tell``).
    - A param set again finds it stored and leaves it.
    - While ``ask_key`` is set (by ``_ask``), a new trial is made with the key as a system attr, unless a RUNNING
      trial already holds it. If the create itself ran twice (Optuna retries inside it), the key's later trials are
      failed at once, tagged ``ASK_DUPLICATE``: they hold no params and never ran. A trial's first heartbeat is
      recorded as it is made, so that a worker killed while it asks leaves trials that go stale (Optuna fails and
      retries them) instead of RUNNING ones that no check ever ends."""

    ask_key: str | None = None

    def _create_new_trial(
        self, study_id: int, template_trial: optuna.trial.FrozenTrial | None = None
    ) -> optuna.trial.FrozenTrial:
        key = self.ask_key
        if template_trial is not None or key is None:  # an enqueued trial, or an ask outside ``_ask``
            return _retried(lambda: _RDB._create_new_trial(self, study_id, template_trial))
        return _retried(lambda: self._create_keyed(study_id, key))

    def _create_keyed(self, study_id: int, key: str) -> optuna.trial.FrozenTrial:
        made = self._made(study_id, key)
        if not made:
            keyed = optuna.trial.create_trial(state=optuna.trial.TrialState.RUNNING, system_attrs={ASK_KEY: key})
            _RDB._create_new_trial(self, study_id, keyed)
            made = self._made(study_id, key)
        first, *twice = made
        for trial in twice:
            self.set_trial_system_attr(trial._trial_id, ASK_DUPLICATE, first.number)
            self.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)
        if self.get_heartbeat_interval() is not None:
            self.record_heartbeat(first._trial_id)  # a worker killed before its batch beats: this one goes stale
        return first

    def _made(self, study_id: int, key: str) -> list[optuna.trial.FrozenTrial]:
        running = self.get_all_trials(study_id, states=(optuna.trial.TrialState.RUNNING,))
        return sorted((t for t in running if t.system_attrs.get(ASK_KEY) == key), key=lambda t: t.number)

    def _set_trial_param(
        self,
        trial_id: int,
        param_name: str,
        param_value_internal: float,
        distribution: optuna.distributions.BaseDistribution,
        previous_distribution: optuna.distributions.BaseDistribution | None,
    ) -> None:
        tried: list[bool] = []

        def once() -> None:
            if tried and param_name in _RDB.get_trial(self, trial_id).params:  # stored; its reply was lost
                return
            tried.append(True)
            _RDB._set_trial_param(self, trial_id, param_name, param_value_internal, distribution, previous_distribution)

        _retried(once)


for _name in RETRIED:
    setattr(StudyStorage, _name, _retrying(_name))
