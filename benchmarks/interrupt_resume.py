"""A sweep killed halfway and run again: ``python -m src.train -m experiment=paper_grid 'seed=range(N)'`` on a fresh
MLflow store, killed (SIGKILL to its process group: the driver and its workers, no clean-up) once a given share of
its jobs' runs are FINISHED, then the same command again on the same store and sweep folder.

    python benchmarks/interrupt_resume.py [--seeds 1000] [--at 0.5]

Prints the first run's wall time until the kill and the jobs FINISHED by then; the rerun's wall time, CPU time,
driver CPU time and the driver's peak memory, the jobs it found finished and the jobs it trained (from its log),
its seconds from its start until it had found them, the driver's CPU from planning to the report per job trained,
and the report's seconds; then the store's check: every job FINISHED exactly once (by config hash), with its 50
per-episode returns and its output dir, and the job runs by status.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import ROOT, measured_run  # noqa: E402
from benchmarks.paper_grid_e2e import JOBS_PER_SEED, breakdown, check, stamp  # noqa: E402

JOB_STATUS = (
    "SELECT r.status, count(*), count(DISTINCT h.value) FROM runs r "
    "JOIN tags t ON t.run_uuid = r.run_uuid AND t.key = 'run_kind' AND t.value = 'job' "
    "JOIN tags h ON h.run_uuid = r.run_uuid AND h.key = 'config_hash' GROUP BY r.status"
)


def job_status(db: Path) -> dict[str, tuple[int, int]]:
    """{status: (job runs, distinct config hashes)} of the store's job runs (read-only, beside the writer)."""
    if not db.exists():
        return {}
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=60) as connection:
        try:
            return {status: (n, hashes) for status, n, hashes in connection.execute(JOB_STATUS)}
        except sqlite3.OperationalError:  # the schema is not made yet
            return {}


def killed_run(arguments: list[str], store: Path, jobs: int, at: float) -> tuple[float, int]:
    """The command, SIGKILLed with its workers once ``at`` of ``jobs`` are FINISHED: (seconds until then, jobs
    FINISHED once it is dead)."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{store / 'mlflow.db'}"}
    command = [sys.executable, "-m", "src.train", *arguments, f"hydra.sweep.dir={store / 'multirun'}"]
    log = open(store / "first.log", "w")  # noqa: SIM115 (the process writes it until it is killed)
    start = time.perf_counter()
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                               start_new_session=True)  # fmt: skip
    while process.poll() is None:
        if job_status(store / "mlflow.db").get("FINISHED", (0, 0))[0] >= at * jobs:
            os.killpg(process.pid, signal.SIGKILL)
            break
        time.sleep(2)
    process.wait()
    log.close()
    if process.returncode != -signal.SIGKILL:
        raise SystemExit(f"the first run ended before the kill ({process.returncode}): {store / 'first.log'}")
    return time.perf_counter() - start, job_status(store / "mlflow.db").get("FINISHED", (0, 0))[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=1000)
    parser.add_argument("--at", type=float, default=0.5, help="the share of FINISHED jobs at which to kill")
    args = parser.parse_args()
    jobs = JOBS_PER_SEED * args.seeds
    arguments = ["-m", "experiment=paper_grid", f"seed=range({args.seeds})"]
    with tempfile.TemporaryDirectory() as folder:
        store = Path(folder)
        until_kill, finished = killed_run(arguments, store, jobs, args.at)
        left = job_status(store / "mlflow.db")
        print(f"first run: killed after {until_kill:.1f}s with {finished} of {jobs} jobs FINISHED; job runs by "
              f"status {({s: n for s, (n, _) in left.items()})}", flush=True)  # fmt: skip
        started = time.time()
        rerun = measured_run(ROOT, arguments, store)
        lines = [line for line in rerun.output.splitlines() if line.startswith("[")]
        resumed = [re.search(r"(\d+) jobs already finished, (\d+) to train", line) for line in lines]
        skipped, trained = (sum(int(m[k]) for m in resumed if m) for k in (1, 2))
        training = next(stamp(line) for line in lines if "already finished" in line)
        phases = breakdown(rerun.output, started, time.time()) if trained else {"driver_jobs_cpu": 0.0, "report": 0.0}
        print(f"rerun: wall={rerun.wall:.1f}s cpu={rerun.cpu:.1f}s driver_cpu={rerun.driver_cpu:.1f}s "
              f"driver_peak={rerun.peak_mb:.0f}MB found finished={skipped} trained={trained} "
              f"(expected {jobs - finished}); found them {training - started:.1f}s after its start; the driver's "
              f"CPU from planning to the report {phases['driver_jobs_cpu']:.1f}s "
              f"({phases['driver_jobs_cpu'] / max(trained, 1) * 1e3:.2f} ms a job trained); "
              f"report {phases['report']:.1f}s",
              flush=True)  # fmt: skip
        status = job_status(store / "mlflow.db")
        runs, hashes = status["FINISHED"]
        if not (runs == hashes == jobs and trained == jobs - finished and skipped == finished):
            raise SystemExit(f"resume went wrong: {status}, trained {trained}, skipped {skipped}")
        print(f"store: {check(store, jobs, 50)}; job runs by status {({s: n for s, (n, _) in status.items()})}; "
              f"every job FINISHED once", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
