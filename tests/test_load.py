"""Load: four Optuna workers on one PostgreSQL study, each with its own sweep on a tracking server (PostgreSQL
behind it too), 10 trials each (CI; ``LOAD_TRIALS_EACH=50`` for the 200 trials of docs/scaling.md). No trial fails,
no param set is drawn twice, every trial's run ends FINISHED. Prints trials per minute and the server's and the
database's peak memory (run with ``-s``)."""

import os
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient

from tests.conftest import mlflow_server

pytestmark = pytest.mark.slow
WORKERS, TRIALS_EACH = 4, int(os.environ.get("LOAD_TRIALS_EACH", "10"))


def _rss_kib(pid: int) -> int:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:  # gone meanwhile
        return 0
    return next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS:")), 0)


def _tree(root: int) -> list[int]:
    """``root`` and every process descending from it."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo += parents.get(pid, [])
    return found


class PeakMemory:
    """The highest total resident memory of each named process tree, sampled every 0.5 s in a thread."""

    def __init__(self, roots: dict[str, int]) -> None:
        self.roots, self.peak = roots, dict.fromkeys(roots, 0)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self.stop.is_set():
            for name, root in self.roots.items():
                self.peak[name] = max(self.peak[name], sum(_rss_kib(pid) for pid in _tree(root)))
            self.stop.wait(0.5)

    def __enter__(self) -> "PeakMemory":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()


def test_four_workers_share_one_study_under_load(tmp_path, postgres_url, postgres_server):
    storage, tracking = postgres_url("optuna"), postgres_url("mlflow")
    MlflowClient(tracking).search_experiments()  # the schemas before anyone else
    optuna.create_study(study_name="other", storage=storage)
    postmaster = int(Path(postgres_server.data / "postmaster.pid").read_text().split()[0])
    with mlflow_server(tmp_path, "--workers", "2", backend=tracking) as server:
        command = [sys.executable, "-m", "src.train", "-m", "hparams_search=stability",
                   "hydra.sweeper.confirm.enabled=false",
                   f"hydra.sweeper.n_trials={TRIALS_EACH}", "hydra.sweeper.trials_per_batch=10",
                   "hydra.sweeper.seeds_per_trial=2", "train.episodes=4", "hydra.launcher.workers=1",
                   "mlflow.log_agent=false", f"hydra.sweeper.storage={storage}"]  # fmt: skip
        env = {**os.environ, "MLFLOW_TRACKING_URI": server.url}
        assert server.process is not None
        with PeakMemory({"server": server.process.pid, "database": postmaster}) as memory:
            start = time.monotonic()
            workers = [
                subprocess.Popen(
                    [*command, f"hydra.sweep.dir={tmp_path / f'w{k}'}"],
                    cwd=tmp_path,
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )  # fmt: skip
                for k in range(WORKERS)
            ]
            try:
                outputs = [w.communicate(timeout=1500)[0] for w in workers]
            finally:
                for w in workers:
                    if w.poll() is None:
                        w.kill()
            elapsed = time.monotonic() - start
        assert [w.returncode for w in workers] == [0] * WORKERS, [o[-3000:] for o in outputs]
        client = MlflowClient(server.url)
        experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
        runs = []
        for kind in ("sweep", "trial", "job", "setup"):
            runs += client.search_runs([experiment], f"tags.run_kind = '{kind}'", max_results=1000)
    trials = optuna.load_study(study_name="stability", storage=storage).trials
    n = WORKERS * TRIALS_EACH
    assert Counter(t.state for t in trials) == {optuna.trial.TrialState.COMPLETE: n}  # no FAIL, none pruned
    assert len({tuple(sorted(t.params.items())) for t in trials}) == n  # no param set twice
    assert Counter((r.data.tags["run_kind"], r.info.status) for r in runs) == {
        ("sweep", "FINISHED"): WORKERS, ("trial", "FINISHED"): n, ("job", "FINISHED"): 2 * n, ("setup", "FINISHED"): n,
    }  # fmt: skip
    trial_runs = {r.info.run_id for r in runs if r.data.tags["run_kind"] == "trial"}
    assert {t.user_attrs["mlflow_run_id"] for t in trials} == trial_runs  # every trial's run ended FINISHED
    print(f"\nload: {n} trials ({2 * n} jobs), {WORKERS} workers, {elapsed:.0f} s: {n / elapsed * 60:.0f} trials/min;"
          f" peak RSS: tracking server {memory.peak['server'] / 1024:.0f} MiB,"
          f" PostgreSQL {memory.peak['database'] / 1024:.0f} MiB")  # fmt: skip
