"""The seed of each Optuna worker's sampler: distinct among the workers of a study, whatever their timing."""

from types import SimpleNamespace

from hydra_plugins.ddqn_stability._optuna import OptunaStudySweeper
from src.tracking.provenance import base_tags
from src.tracking.run_schema import RunKind, Tag
from src.tracking.runs import Tracker
from src.tracking.sweep_runs import Sweep


def test_workers_that_tag_at_once_get_distinct_sampler_seeds(tracking_uri):
    """A study's first worker keeps the sampler's seed; workers that each see the other (both tagged their sweep
    runs before either looked) get offsets of their own, where counting the workers gave both the same seed."""
    tracker = Tracker(tracking_uri, "ddqn-stability")
    settings = SimpleNamespace(study_name="s", storage="sqlite:///unused.db", confirm=SimpleNamespace(enabled=False))
    sweeps = [
        Sweep(tracking_uri, tracker.experiment_id, f"sweep{k}", tracker.client.create_run(
            tracker.experiment_id, tags=base_tags(RunKind.SWEEP)).info.run_id)
        for k in range(3)
    ]  # fmt: skip
    first = OptunaStudySweeper(settings)._seed_offset(tracker, sweeps[0])
    tracker.set_tags(sweeps[2].run_id, {Tag.STUDY_NAME: "s"})  # worker 2 tagged, and has not looked yet
    later = [OptunaStudySweeper(settings)._seed_offset(tracker, s) for s in sweeps[1:]]
    assert first == 0 and 0 not in later and len(set(later)) == 2
    assert all(0 < o < 2**31 + 1 for o in later)  # seed + offset stays a valid numpy seed
    assert OptunaStudySweeper(settings)._seed_offset(tracker, sweeps[1]) == later[0]  # the same worker, the same seed
