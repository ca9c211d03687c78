"""Plan, execute and the local backend: results do not depend on where parts run; failures and interrupts stop
the workers; bad jobs are refused together, before anything runs."""

import multiprocessing
import os
import signal
from unittest.mock import patch

import numpy as np
import pytest

from src.config import ConfigError
from src.engine.spec import AgentSpec, SharedSpec
from src.execution.backends import LocalBackend
from src.execution.batch import SetupJobs
from src.execution.execute import Part, execute
from src.execution.plan import chunks, plan_jobs, populations
from src.execution.split import balanced_split
from tests.test_population import MIXED, SHORT


def run(backend: LocalBackend, parts: list[Part]) -> tuple[dict[int, np.ndarray], list[int]]:
    results, started = {}, []
    backend.run(
        parts,
        lambda arrived: results.update((k, r.episode_return) for k, r in arrived),
        lambda p: started.append(p.keys[0]),
    )
    return results, started


@pytest.fixture(scope="module")
def in_process() -> dict[int, np.ndarray]:
    results = {}
    execute(Part(SHORT, MIXED, list(range(len(MIXED)))), lambda k, r: results.__setitem__(k, r.episode_return))
    return results


@pytest.mark.parametrize("start_method", ["fork", "spawn", "forkserver"])
def test_every_start_method_gives_the_same_results(in_process, start_method):
    split = balanced_split(MIXED, 2)
    parts = [Part(SHORT, [MIXED[i] for i in p], p) for p in split]
    results, started = run(LocalBackend(2, start_method), parts)
    assert sorted(results) == list(range(len(MIXED))) and started == [p[0] for p in split]
    for k, returns in in_process.items():
        np.testing.assert_array_equal(results[k], returns)


def test_every_worker_runs_before_the_driver_starts_its_parts_jobs_and_before_their_results(monkeypatch):
    """The driver's work for a part's start (its jobs' output dirs and hooks) overlaps the part's training, and
    every worker is busy before it: the first parts' workers start before any of their starts."""
    split = balanced_split(MIXED, 3)
    parts = [Part(SHORT, [MIXED[i] for i in p], p) for p in split]
    part_of = {key: n for n, p in enumerate(split) for key in p}
    events: list[tuple[str, int]] = []
    start_process = multiprocessing.context.ForkProcess.start

    def start(process) -> None:
        part = process._args[0]  # which start() lets go of
        start_process(process)
        events.append(("worker", part_of[part.keys[0]]))

    monkeypatch.setattr(multiprocessing.context.ForkProcess, "start", start)
    LocalBackend(2).run(
        parts,
        lambda arrived: events.extend(("result", part_of[k]) for k, _ in arrived),
        lambda part: events.append(("start", part_of[part.keys[0]])),
    )
    assert events[:4] == [("worker", 0), ("worker", 1), ("start", 0), ("start", 1)]
    for n in range(len(parts)):
        assert events.index(("worker", n)) < events.index(("start", n)) < events.index(("result", n))
    assert events.index(("worker", 2)) + 1 == events.index(("start", 2))  # a later part: once a worker is free


def test_a_failing_worker_stops_the_run_with_its_traceback():
    good = Part(SharedSpec(episodes=200), [AgentSpec()], [0])
    bad = Part(SHORT, [AgentSpec(capacity=0)], [1])
    with pytest.raises(RuntimeError, match="cannot train this population"):
        run(LocalBackend(2), [good, bad])
    assert multiprocessing.active_children() == []


def test_a_worker_killed_mid_part_stops_the_run_with_what_it_was_sent():
    """A worker dies without a word (SIGKILL, the OOM killer): the run raises instead of waiting for it for good,
    after handing over every result that had arrived; no worker is left behind."""
    short = Part(SharedSpec(episodes=20), [AgentSpec()], [0])
    long = Part(SharedSpec(episodes=2000), [AgentSpec(seed=s) for s in range(20)], list(range(1, 21)))
    received: list[int] = []

    def kill_the_workers(arrived):  # the short part's result is in: the long one is still training
        received.extend(k for k, _ in arrived)
        for child in multiprocessing.active_children():
            os.kill(child.pid, signal.SIGKILL)

    with pytest.raises(RuntimeError, match="a worker process died: killed by SIGKILL"):
        LocalBackend(2).run([long, short], kill_the_workers, lambda part: None)
    assert received == [0] and multiprocessing.active_children() == []


def test_an_interrupted_driver_leaves_no_worker_behind():
    parts = [Part(SharedSpec(episodes=300), [AgentSpec(seed=s) for s in range(20)], list(range(20))) for _ in range(2)]

    def interrupt(arrived):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        LocalBackend(2).run(parts, interrupt, lambda part: None)
    assert multiprocessing.active_children() == []


def test_backend_settings_are_checked():
    with pytest.raises(ValueError, match="start_method"):
        LocalBackend(2, "thread")
    with pytest.raises(ValueError, match="workers"):
        LocalBackend(0)


def test_every_bad_job_is_reported_at_once(make_cfg, tracking_uri):
    cfgs = [make_cfg("agent.batch_size=0"), make_cfg(), make_cfg("agent.lr=-1")]
    with pytest.raises(ConfigError) as error:
        plan_jobs([SetupJobs.alone(cfg, i) for i, cfg in enumerate(cfgs)])
    assert "job 0" in str(error.value) and "agent.batch_size" in str(error.value)
    assert "job 2" in str(error.value) and "agent.lr" in str(error.value) and "job 1" not in str(error.value)


def test_jobs_group_by_shared_spec_and_trial_seeds_stay_together(make_cfg):
    cfgs = [make_cfg(f"seed={s}", f"mlflow.parent_run_id=trial{s // 3}") for s in range(6)]
    cfgs.append(make_cfg("agent.network.hidden_sizes=[8]"))
    jobs = plan_jobs([SetupJobs.alone(cfg, i) for i, cfg in enumerate(cfgs)])
    assert len({j.config_hash for j in jobs}) == 7
    assert [len(p.jobs) for p in populations(jobs)] == [6, 1]
    assert [[j.index for j in c] for c in chunks(jobs[:6], 2)] == [[0, 1, 2], [3, 4, 5]]


def test_split_keeps_groups_together_and_balances():
    agents = [AgentSpec(seed=s, batch_size=b) for s in range(4) for b in (10, 150)]
    parts = balanced_split(agents, 2)
    assert sorted(i for p in parts for i in p) == list(range(8)) and [len(p) for p in parts] == [4, 4]
    assert balanced_split(agents, 2, groups=[None] * 8) == parts
    grouped = balanced_split(agents, 2, groups=["a", "a", "a", "b", "b", "b", "c", "c"])
    assert sorted(map(sorted, grouped)) == [[0, 1, 2, 6, 7], [3, 4, 5]]


def test_split_spreads_each_seeds_agents_over_the_parts():
    agents = [AgentSpec(seed=s, capacity=c) for c in (50, 100, 150, 200) for s in range(4)]  # seeds inner, as a grid
    parts = balanced_split(agents, 2)
    for seed in range(4):
        assert [sum(agents[i].seed == seed for i in p) for p in parts] == [2, 2]
    assert sorted(i for p in parts for i in p) == list(range(16))


def test_the_kernels_build_is_part_of_a_jobs_identity(monkeypatch):
    from src.engine import kernels as native
    from src.engine.loop import engine_identity
    from src.execution.plan import config_hash

    resolved = {
        "seed": 0,
        "agent": {"lr": 0.001},
        "engine": {"name": "native", "device": "cpu"},
        "env": {"id": "Acrobot-v1", "backend": "gymnasium"},
        "mlflow": {"experiment": "x"},
    }
    here = config_hash(resolved)
    assert config_hash({**resolved, "mlflow": {"experiment": "y"}}) == here  # tracking keys are not identity
    assert config_hash({**resolved, "engine": {"name": "torch", "device": "cpu"}}) != here  # nor mixes engines
    envpool = {**resolved, "env": {"id": "Acrobot-v1", "backend": "envpool"}}
    assert (with_envpool := config_hash(envpool)) != here  # nor env backends
    with patch("src.execution.plan.env_backend_identity", lambda backend: f"{backend} 0.0.1"):
        assert config_hash(envpool) != with_envpool  # nor their versions
    with patch("src.engine.loop.engine_source", lambda: "another version"):
        engine_identity.cache_clear()
        assert config_hash(resolved) != here  # the engine's code: an upgrade that changes numbers trains again
    native.build_identity.cache_clear()
    engine_identity.cache_clear()
    monkeypatch.setenv("DDQN_STABILITY_BUILD", "portable")
    try:
        assert "portable" in native.build_identity() and config_hash(resolved) != here
    finally:
        native.build_identity.cache_clear()
        engine_identity.cache_clear()
