"""The Ray backend: parts as tasks on a real two-node cluster on this host, and a sweep through the CLI, with the
same results as the local backend."""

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
