"""Runs nested as users read a grid: sweep -> setup -> seeds' jobs, listed in grid and seed order; resumed without
duplicates; and stores of the earlier shape (jobs children of the sweep, setup runs made by the report) still read."""

import numpy as np
import pytest
from mlflow.entities import Metric

from src.execution.backends import LocalBackend
from src.execution.batch import NoHooks, SetupJobs
from src.execution.driver import train_jobs
from src.execution.plan import job_params, plan_jobs
from src.sweep import report
from src.tracking.provenance import base_tags
from src.tracking.run_schema import RunKind, Tag, runs_filter, setup_of, setup_params
from src.tracking.runs import Record, Tracker, now_ms
from src.tracking.sqlstore import NewRun
from src.tracking.sweep_runs import Sweep

GRID = [(capacity, batch) for capacity in (100, 50) for batch in (10, 5)]  # Hydra's order; not sorted


@pytest.fixture
def sweep(tracking_uri) -> Sweep:
    """A sweep run, as a multirun's sweep callback opens it."""
    tracker = Tracker(tracking_uri, "ddqn-stability")
    (run_id,) = tracker.open([NewRun("sweep-s1", base_tags(RunKind.SWEEP, sweep_id="s1"), {})])
    return Sweep(tracking_uri, tracker.experiment_id, "s1", run_id)


def grid_cfgs(make_cfg, seeds=range(2)) -> list[SetupJobs]:
    """The grid's jobs as setups, as the launcher hands them over: one config per setup, its first seed's."""
    setups = []
    for c, b in GRID:
        overrides = [[f"replay.capacity={c}", f"agent.batch_size={b}", f"seed={s}", "train.episodes=3"] for s in seeds]
        indices = list(range(len(setups) * len(seeds), (len(setups) + 1) * len(seeds)))
        setups.append(SetupJobs(make_cfg(*overrides[0]), indices, list(seeds), overrides))
    return setups


def children(tracker: Tracker, parent: str, kind: RunKind) -> list:
    """The runs of ``kind`` under ``parent``, as MLflow's runs table lists them (newest start first)."""
    found = tracker.client.search_runs(
        [tracker.experiment_id], f"{runs_filter(kind)} and tags.`{Tag.PARENT}` = '{parent}'", max_results=1000
    )
    return list(found)


def test_setups_are_children_of_the_sweep_and_parents_of_their_seeds_in_grid_order(make_cfg, sweep, tmp_path):
    tracker = Tracker(sweep.uri, "ddqn-stability")
    train_jobs(grid_cfgs(make_cfg), NoHooks(), LocalBackend(workers=1), sweep=sweep)
    setups = children(tracker, sweep.run_id, RunKind.SETUP)
    assert [r.info.run_name for r in setups] == ["cap100-b10", "cap100-b5", "cap50-b10", "cap50-b5"]
    assert all(r.info.status == "FINISHED" and r.data.tags[Tag.SWEEP_ID] == "s1" for r in setups)
    assert children(tracker, sweep.run_id, RunKind.JOB) == []
    for setup in setups:
        seeds = children(tracker, setup.info.run_id, RunKind.JOB)
        assert [r.info.run_name for r in seeds] == [f"{setup.info.run_name}-s{s}" for s in range(2)]
        assert {setup_of(r.data.params) for r in seeds} == {setup.data.tags[Tag.SETUP]}
        assert setup.data.params == setup_params(seeds[0].data.params)

    # the same grid with a third seed: the finished jobs are skipped, the setup runs reused, and the new seeds join
    again = NoHooks()
    train_jobs(grid_cfgs(make_cfg, range(3)), again, LocalBackend(workers=1), sweep=sweep)
    assert len(again.values) == 12
    assert [r.info.run_id for r in children(tracker, sweep.run_id, RunKind.SETUP)] == [r.info.run_id for r in setups]
    assert len(tracker.client.search_runs([tracker.experiment_id], runs_filter(RunKind.JOB))) == 12
    for setup in setups:
        seeds = children(tracker, setup.info.run_id, RunKind.JOB)
        assert sorted(r.data.params["seed"] for r in seeds) == ["0", "1", "2"]
        assert all(r.info.status == "FINISHED" for r in seeds)

    # MLflow's runs table (newest first, 100 at a time) lists the sweep run, then its setups in grid order, then
    # the jobs: parents are never buried under their children, also after a rerun added jobs
    newest = tracker.client.search_runs([tracker.experiment_id], order_by=["attributes.start_time DESC"])
    assert [r.info.run_id for r in newest[:5]] == [sweep.run_id, *(r.info.run_id for r in setups)]
    assert {r.data.tags["run_kind"] for r in newest[5:]} == {"job"}

    # the report fills in the setup runs: metrics, no new run
    table = report(tracker, sweep, out_dir=str(tmp_path))
    assert len(table) == 4
    filled = children(tracker, sweep.run_id, RunKind.SETUP)
    assert [r.info.run_id for r in filled] == [r.info.run_id for r in setups]
    assert all(r.info.status == "FINISHED" and r.data.metrics["n_seeds"] == 3 for r in filled)


def test_a_sweeps_finished_jobs_read_in_one_query_equal_mlflows_search(make_cfg, sweep, monkeypatch):
    """A rerun finds the finished jobs with one Core query on a database store: what MLflow's search gives."""
    from src.tracking import sweep_runs

    tracker = Tracker(sweep.uri, "ddqn-stability")
    train_jobs(grid_cfgs(make_cfg), NoHooks(), LocalBackend(workers=1), sweep=sweep)
    (killed,) = tracker.open(
        [NewRun("left", {Tag.KIND: RunKind.JOB, Tag.SWEEP_ID: sweep.sweep_id, Tag.CONFIG_HASH: "x"}, {})]
    )
    tracker.kill([killed])  # not finished: not found
    found = sweep.finished_jobs(tracker.client)
    monkeypatch.setattr(sweep_runs, "sql_engine", lambda client: None)  # as on a tracking server: MLflow's search
    assert found == sweep.finished_jobs(tracker.client)
    assert len(found) == 8 and "x" not in found
    assert all(set(summary) == set(sweep_runs.SUMMARY) for _, summary in found.values())


def test_an_interrupted_batch_kills_its_setup_runs_and_a_rerun_reopens_them(make_cfg, sweep, monkeypatch):
    tracker = Tracker(sweep.uri, "ddqn-stability")

    def interrupted(self, parts, record, starting):
        raise KeyboardInterrupt

    with monkeypatch.context() as patched, pytest.raises(KeyboardInterrupt):
        patched.setattr(LocalBackend, "run", interrupted)
        train_jobs(grid_cfgs(make_cfg), NoHooks(), LocalBackend(workers=1), sweep=sweep)
    setups = children(tracker, sweep.run_id, RunKind.SETUP)
    assert len(setups) == 4 and {r.info.status for r in setups} == {"KILLED"}
    train_jobs(grid_cfgs(make_cfg), NoHooks(), LocalBackend(workers=1), sweep=sweep)
    after = children(tracker, sweep.run_id, RunKind.SETUP)
    assert [r.info.run_id for r in after] == [r.info.run_id for r in setups]
    assert {r.info.status for r in after} == {"FINISHED"}


def test_setups_planned_at_once_elsewhere_are_taken_not_duplicated(sweep, monkeypatch):
    """Two processes plan one setup at once (joblib's workers): the later one's run, of the same derived id, is
    refused, and it takes the other's."""
    first, second = Tracker(sweep.uri, "ddqn-stability"), Tracker(sweep.uri, "ddqn-stability")
    wanted = {key: NewRun(f"setup-{key}", sweep.setup_tags(key), {}) for key in "ab"}
    mine = sweep.open_setups(first, {"a": wanted["a"]})
    searched_before = Sweep.setup_runs
    calls = []

    def late_search(self, client):  # the second process searched before the first created its runs
        calls.append(1)
        return {} if len(calls) == 1 else searched_before(self, client)

    monkeypatch.setattr(Sweep, "setup_runs", late_search)
    theirs = sweep.open_setups(second, wanted)
    assert theirs["a"] == mine["a"] and len(calls) == 2
    assert len(sweep.setup_runs(first.client)) == 2
    assert theirs["a"] not in second.open_runs and theirs["b"] in second.open_runs  # another process holds a


def old_shape_store(make_cfg, tracker: Tracker, sweep: Sweep, finished_seeds: int) -> None:
    """A sweep tracked before setups were planned: its jobs children of the sweep run, and setup runs (children of
    the sweep run too) that its report made at the end."""
    jobs = plan_jobs(grid_cfgs(make_cfg, range(finished_seeds)))
    runs = [
        NewRun(
            f"job-{job.index}",
            base_tags(RunKind.JOB, seed=str(job.agent.seed), config_hash=job.config_hash) | sweep.child_tags(),
            job_params(job.resolved),
        )
        for job in jobs
    ]
    rng, now = np.random.default_rng(0), now_ms()
    summary = ("convergence_stability", "learnings", "mean_return")
    records = {
        run_id: Record(
            [Metric("episode_return", float(v), now, step) for step, v in enumerate(rng.uniform(0, 200, 3), 1)]
            + [Metric(name, 0.5, now, 0) for name in summary]
        )
        for run_id in tracker.open(runs)
    }
    tracker.finish(records)
    setups = {setup_of(run.params): setup_params(run.params) for run in runs}
    made = tracker.open([NewRun(f"setup-{key}", sweep.setup_tags(key), params) for key, params in setups.items()])
    tracker.finish({run_id: Record() for run_id in made})


def test_an_old_store_reports_and_resumes_into_its_setup_runs(make_cfg, sweep, tmp_path):
    tracker = Tracker(sweep.uri, "ddqn-stability")
    old_shape_store(make_cfg, tracker, sweep, finished_seeds=2)
    old_setups = {r.info.run_id for r in children(tracker, sweep.run_id, RunKind.SETUP)}
    old_jobs = {r.info.run_id for r in children(tracker, sweep.run_id, RunKind.JOB)}
    assert len(old_setups) == 4 and len(old_jobs) == 8

    table = report(tracker, sweep, out_dir=str(tmp_path / "before"))  # the report of an old sweep
    assert len(table) == 4 and set(table["n_seeds"]) == {2}
    filled = children(tracker, sweep.run_id, RunKind.SETUP)
    assert {r.info.run_id for r in filled} == old_setups and all(r.data.metrics["n_seeds"] == 2 for r in filled)

    hooks = NoHooks()  # the old sweep resumed with a third seed: only it trains, under the old setup runs
    train_jobs(grid_cfgs(make_cfg, range(3)), hooks, LocalBackend(workers=1), sweep=sweep)
    assert {o.run_id for o in hooks.values.values()} >= old_jobs
    assert {r.info.run_id for r in children(tracker, sweep.run_id, RunKind.SETUP)} == old_setups
    for setup in filled:
        (new,) = children(tracker, setup.info.run_id, RunKind.JOB)
        assert new.data.params["seed"] == "2" and new.info.status == "FINISHED"
    table = report(tracker, sweep, out_dir=str(tmp_path / "after"))
    assert set(table["n_seeds"]) == {3}
    assert {r.info.run_id for r in children(tracker, sweep.run_id, RunKind.SETUP)} == old_setups
