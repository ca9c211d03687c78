"""Faults injected into the real components of a sweep, each started here: the tracking server stops, a Ray worker
node dies, the disk fills. After each, the sweep (or its rerun) ends with exactly the FINISHED runs and curves of an
undisturbed sweep: no run lost, none twice, none left RUNNING. Each prints what it measured (run with ``-s``)."""

import os
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from tests.conftest import free_port, mlflow_server, until
from tests.test_sweep import GRID, ROOT, curve, multirun

pytestmark = pytest.mark.slow
# ≈ 9 s of training in 6 parts one after another: a fault can land with most of the grid still to do
SLOW = ["train.episodes=120", "hydra.launcher.population_size=2", "hydra.launcher.workers=1"]


def sweep_process(tmp_path: Path, uri: str, name: str, *overrides: str, **env: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "src.train", "-m", *GRID, *overrides, f"hydra.sweep.dir={tmp_path / name}"]
    return subprocess.Popen(
        command,
        cwd=ROOT,
        env={**os.environ, "MLFLOW_TRACKING_URI": uri, **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def lines(process: subprocess.Popen, seen: list[str]) -> Iterator[str]:
    """The process's output lines as they come (each also kept in ``seen``), until it exits."""
    assert process.stdout is not None
    for line in process.stdout:
        seen.append(line)
        yield line


def read_until(process: subprocess.Popen, seen: list[str], text: str) -> float:
    """Read the output until a line holds ``text``: when it came (time.monotonic)."""
    for line in lines(process, seen):
        if text in line:
            return time.monotonic()
    raise AssertionError(f"the sweep exited ({process.wait()}) before {text!r}:\n{''.join(seen)[-3000:]}")


def wait_for_finished_jobs(uri: str, count: int, process: subprocess.Popen) -> None:
    """Until the sweep has recorded ``count`` jobs FINISHED, while it runs."""
    client = MlflowClient(uri)

    def finished() -> bool:
        experiment = client.get_experiment_by_name("ddqn-stability")
        return bool(experiment) and len(client.search_runs([experiment.experiment_id], FINISHED_JOBS)) >= count

    assert until(finished, f"{count} jobs FINISHED", process, seconds=600), "the sweep ended before the fault"


FINISHED_JOBS = "tags.run_kind = 'job' and attributes.status = 'FINISHED'"


def outcome(uri: str) -> tuple[dict, Counter]:
    """The FINISHED jobs' curves by (capacity, batch size, seed), every run's (kind, status), and no job twice."""
    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id], max_results=5000)
    finished = [r for r in runs if r.data.tags["run_kind"] == "job" and r.info.status == "FINISHED"]
    assert max(Counter(r.data.tags["config_hash"] for r in finished).values()) == 1, "a job FINISHED twice"
    curves = {
        (r.data.params["replay.capacity"], r.data.params["agent.batch_size"], r.data.params["seed"]): curve(client, r)
        for r in finished
    }
    return curves, Counter((r.data.tags["run_kind"], r.info.status) for r in runs)


@dataclass(frozen=True)
class Undisturbed:
    curves: dict  # the grid's curves
    artifacts: Path  # the folder of its runs' artifacts


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory: pytest.TempPathFactory) -> Undisturbed:
    """A sweep that nothing disturbed, once for every test here (training is deterministic)."""
    folder = tmp_path_factory.mktemp("faults")
    uri = f"sqlite:///{folder / 'undisturbed' / 'mlflow.db'}"
    multirun(folder, uri, *SLOW, name="undisturbed")
    curves, _ = outcome(uri)
    assert len(curves) == 12
    return Undisturbed(curves, folder / "undisturbed" / "ddqn-stability")


def test_the_tracking_server_stops_mid_sweep_and_comes_back(tmp_path, undisturbed):
    port = free_port()
    server = mlflow_server(tmp_path, port=port)
    server.start()
    try:
        sweep, seen = sweep_process(tmp_path, server.url, "sweep", *SLOW), []
        wait_for_finished_jobs(server.url, 2, sweep)
        server.stop()
        stopped = time.monotonic()
        noticed = read_until(sweep, seen, "the tracking server is unreachable; waiting up to 300 s")
        server.start()
        restarted = time.monotonic()
        back = read_until(sweep, seen, "the store answers again after")
        seen += sweep.communicate(timeout=600)[0]
        assert sweep.returncode == 0, "".join(seen)[-3000:]
        curves, kinds = outcome(server.url)
    finally:
        server.stop()
    assert kinds == {("job", "FINISHED"): 12, ("setup", "FINISHED"): 4, ("sweep", "FINISHED"): 1}, kinds
    assert curves == undisturbed.curves
    print(f"\nserver down mid-sweep: noticed after {noticed - stopped:.1f} s, carried on {back - restarted:.1f} s "
          f"after the server answered again, runs lost 0")  # fmt: skip


def test_a_server_down_beyond_the_patience_stops_the_sweep_and_a_rerun_resumes(tmp_path, undisturbed):
    port = free_port()
    server = mlflow_server(tmp_path, port=port)
    server.start()
    try:
        # the key (its default source, the environment variable, is tested in test_cli); the rerun below waits the
        # default 300 s and still resumes the same sweep: the patience is not part of its identity
        sweep, seen = sweep_process(tmp_path, server.url, "sweep", *SLOW, "mlflow.server_patience=5"), []
        wait_for_finished_jobs(server.url, 2, sweep)
        server.stop()
        stopped = time.monotonic()
        read_until(sweep, seen, "waiting up to 5 s")
        gave_up = read_until(sweep, seen, "the tracking server stayed unreachable for")
        seen += sweep.communicate(timeout=600)[0]
        assert sweep.returncode != 0 and "Run the same command again once it is back" in "".join(seen)
        server.start()
        _, before = outcome(server.url)
        assert before[("job", "RUNNING")] > 0 and 2 <= before[("job", "FINISHED")] < 12, before
        start = time.monotonic()
        out = multirun(tmp_path, server.url, *SLOW, name="again")
        rerun = time.monotonic() - start
        curves, kinds = outcome(server.url)
    finally:
        server.stop()
    assert f"{before[('job', 'FINISHED')]} jobs already finished" in out
    assert "runs its exited driver left RUNNING" in out
    assert curves == undisturbed.curves
    assert kinds[("job", "FINISHED")] == 12 and kinds[("sweep", "FINISHED")] == 1 and kinds[("setup", "FINISHED")] == 4
    assert kinds[("job", "FAILED")] == before[("job", "RUNNING")] and not [k for k in kinds if k[1] == "RUNNING"]
    print(f"\nserver down beyond the patience (5 s): stopped {gave_up - stopped:.1f} s after the server, "
          f"rerun {rerun:.1f} s, runs lost 0")  # fmt: skip


def test_a_ray_worker_node_dies_mid_grid(tmp_path, undisturbed, two_nodes):
    uri = f"sqlite:///{tmp_path / 'ray' / 'mlflow.db'}"
    MlflowClient(uri).search_experiments()  # the store first (MLflow's migrations race)
    address = ["hydra.launcher.backend=ray", f"hydra.launcher.ray.address={two_nodes.address}"]
    sweep = sweep_process(tmp_path, uri, "ray", *SLOW, *address)
    wait_for_finished_jobs(uri, 2, sweep)
    (worker,) = two_nodes.worker_nodes
    worker.kill_raylet()
    killed = time.monotonic()
    output = sweep.communicate(timeout=600)[0]
    done = time.monotonic()
    assert sweep.returncode == 0, output[-3000:]
    curves, kinds = outcome(uri)
    assert kinds == {("job", "FINISHED"): 12, ("setup", "FINISHED"): 4, ("sweep", "FINISHED"): 1}, kinds
    assert curves == undisturbed.curves
    print(f"\nRay worker node killed mid-grid: the grid finished {done - killed:.1f} s later on the head node, "
          f"runs lost 0")  # fmt: skip


@pytest.fixture
def small_disk(tmp_path) -> Iterator[tuple[Path, object]]:
    """A tmpfs of its own (root only), and a function that resizes it (bytes)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small filesystem needs root")
    mount = tmp_path / "small"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)], check=True)

    def resize(size: int) -> None:
        subprocess.run(["mount", "-o", f"remount,size={size}", str(mount)], check=True)

    yield mount, resize
    subprocess.run(["umount", "-l", str(mount)], check=True)


def test_the_disk_fills_while_artifacts_are_written(tmp_path, undisturbed, small_disk):
    mount, resize = small_disk
    page = 4096
    files = [p for p in undisturbed.artifacts.rglob("*") if p.is_file()]
    per_job = sum(-(-p.stat().st_size // page) * page for p in files) // 12
    uri = f"sqlite:///{tmp_path / 'disk' / 'mlflow.db'}"
    MlflowClient(uri).create_experiment("ddqn-stability", artifact_location=mount.as_uri())
    resize(5 * per_job + page)  # room for about 5 jobs' artifacts
    sweep = sweep_process(tmp_path, uri, "disk", *SLOW)
    output = sweep.communicate(timeout=600)[0]
    assert sweep.returncode != 0 and f"no space left for the run's artifacts in {mount}" in output, output[-3000:]
    _, before = outcome(uri)
    assert 1 <= before["job", "FINISHED"] < 12 and before["job", "FAILED"] > 0, before
    assert not [k for k in before if k[1] == "RUNNING"], before
    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    complete = {"config.yaml", "learning_curve.png", "agent"}
    for run in client.search_runs([experiment], FINISHED_JOBS):  # a FINISHED run has all its artifacts
        assert {a.path for a in client.list_artifacts(run.info.run_id)} == complete

    resize(64 * 2**20)  # space freed
    start = time.monotonic()
    out = multirun(tmp_path, uri, *SLOW, name="again")
    rerun = time.monotonic() - start
    curves, kinds = outcome(uri)
    assert f"{before['job', 'FINISHED']} jobs already finished" in out
    assert curves == undisturbed.curves
    assert kinds[("job", "FINISHED")] == 12 and kinds[("sweep", "FINISHED")] == 1 and kinds[("setup", "FINISHED")] == 4
    assert not [k for k in kinds if k[1] == "RUNNING"], kinds
    print(f"\ndisk full: stopped at the failing write ({before['job', 'FINISHED']} jobs FINISHED before it, "
          f"{before['job', 'FAILED']} FAILED); the rerun after freeing space: {rerun:.1f} s, runs lost 0")  # fmt: skip
