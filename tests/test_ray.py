"""The Ray backend: parts as tasks on a real two-node cluster on this host, and a sweep through the CLI, with the
same results as the local backend."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from src.engine.spec import SharedSpec
from src.execution.execute import Part, execute
from src.execution.split import balanced_split
from tests.test_population import MIXED
from tests.test_sweep import curves_by_job, multirun

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow
LOOPBACK = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}  # Ray on 127.0.0.1 only
ROOT = Path(__file__).resolve().parents[1]


def test_parts_run_on_both_nodes_with_the_local_results(two_nodes):
    from src.execution.ray_backend import RayBackend

    shared = SharedSpec(episodes=300)  # long enough for both parts to run at once, even on a loaded machine
    expected = {}
    execute(Part(shared, MIXED, list(range(len(MIXED)))), lambda k, r: expected.__setitem__(k, r.episode_return))
    parts = [Part(shared, [MIXED[i] for i in p], p) for p in balanced_split(MIXED, 2)]
    backend, results, started = RayBackend(5, two_nodes.address), {}, []
    assert backend.workers == 2  # a joined cluster's CPUs
    backend.run(parts, lambda arrived: results.update((k, r.episode_return) for k, r in arrived), started.append)
    assert started == parts and len(backend.nodes) == 2
    assert sorted(results) == sorted(expected)
    for key, returns in expected.items():
        np.testing.assert_array_equal(results[key], returns)


def test_a_sweep_on_ray_records_the_local_curves(tmp_path, monkeypatch):
    for key, value in LOOPBACK.items():
        monkeypatch.setenv(key, value)
    uris = {name: f"sqlite:///{tmp_path / name / 'mlflow.db'}" for name in ("local", "ray")}
    multirun(tmp_path, uris["local"], name="local")
    out = multirun(tmp_path, uris["ray"], "hydra.launcher.backend=ray", name="ray")
    assert "on RayBackend" in out
    local, on_ray = curves_by_job(uris["local"]), curves_by_job(uris["ray"])
    assert len(local) == 12 and local == on_ray


def test_a_local_ray_starts_its_own_while_another_cluster_runs_here(two_nodes):
    """ray.init() would join the last cluster started on the machine and refuse the local CPU count; the local
    backend starts a Ray of its own (two test files under xdist once met this)."""
    code = (
        "import ray\nfrom src.execution.ray_backend import RayBackend\n"
        "RayBackend(workers=1)._connect()\nprint(int(ray.cluster_resources()['CPU']), len(ray.nodes()))\n"
    )
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "PYTHONPATH": str(ROOT)}
    env.pop("RAY_ADDRESS", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split()[-2:] == ["1", "1"]  # its own one-CPU node, not the two-node cluster
