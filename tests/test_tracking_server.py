"""A sweep on Ray recorded on a real ``mlflow server`` (a database backend, artifacts through the server)."""

from collections import Counter
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from tests.conftest import mlflow_server
from tests.test_sweep import curves_by_job, multirun

pytest.importorskip("ray")
pytestmark = pytest.mark.slow


@pytest.fixture
def server(tmp_path):
    with mlflow_server(tmp_path) as server:
        yield server


def test_a_sweep_on_ray_records_every_run_on_a_tracking_server(tmp_path, server, monkeypatch):
    url, artifacts = server.url, tmp_path / "server-artifacts"
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    local = f"sqlite:///{tmp_path / 'local' / 'mlflow.db'}"
    multirun(tmp_path, local, name="local")
    multirun(tmp_path, url, "hydra.launcher.backend=ray", name="server")
    client = MlflowClient(url)
    experiment = client.get_experiment_by_name("ddqn-stability")
    runs = client.search_runs([experiment.experiment_id], max_results=1000)
    assert Counter((r.data.tags["run_kind"], r.info.status) for r in runs) == {
        ("job", "FINISHED"): 12, ("setup", "FINISHED"): 4, ("sweep", "FINISHED"): 1,
    }  # fmt: skip
    assert curves_by_job(url) == curves_by_job(local)
    job = next(r for r in runs if r.data.tags["run_kind"] == "job")
    assert job.info.artifact_uri.startswith("mlflow-artifacts:")  # through the server, no shared filesystem
    assert {a.path for a in client.list_artifacts(job.info.run_id)} == {"config.yaml", "learning_curve.png", "agent"}
    assert len(list(Path(artifacts).rglob("config.yaml"))) == 12
