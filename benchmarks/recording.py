"""Recording against the store's own speed: a sweep's job runs opened and ended through ``Tracker`` on a fresh
sqlite store, against sqlite's own ``executemany`` of the same metric rows into MLflow's metrics table (its
indexes included), the limit for any writer of those rows.

    python benchmarks/recording.py [--jobs 7600] [--episodes 50] [--per-batch 64] [--against REF]

Each job run gets what the driver gives it: its params, its tags, 6 per-episode curves and 5 summary metrics
(made here, not trained), ended in batches of ``--per-batch`` runs as results arrive. Prints, per side, the seconds
and metric rows per second of opening and ending the runs, and of the raw inserts, in the same process.
``--against REF`` measures commit REF the same way first (a temporary git worktree), in the same run.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.checkouts import ROOT, checkout  # noqa: E402

CURVES = ("episode_return", "episode_length", "loss", "mean_max_q", "grad_steps", "temperature")
SUMMARY = ("convergence_stability", "learnings", "mean_return", "episodes_out_of_bounds", "diverged_at_episode")


def measure(jobs: int, episodes: int, per_batch: int) -> dict:
    """In this process: the runs through ``Tracker`` on a fresh store, then the raw inserts of their rows."""
    from mlflow.entities import Metric

    from src.tracking.runs import Record, Tracker
    from src.tracking.sqlstore import NewRun

    rng = np.random.default_rng(0)
    params = {f"group{g}.key{k}": str(rng.integers(1000)) for g in range(8) for k in range(10)}
    with tempfile.TemporaryDirectory() as folder:
        tracker = Tracker(f"sqlite:///{folder}/mlflow.db", "recording")
        runs = [NewRun(f"job-{i}", {"kind": "job", "seed": str(i)}, params | {"seed": str(i)}) for i in range(jobs)]
        start = time.perf_counter()
        ids = tracker.open(runs)
        opened = time.perf_counter() - start
        order = rng.permutation(jobs)  # results arrive in any order
        start = time.perf_counter()
        for first in range(0, jobs, per_batch):
            records = {}
            for i in order[first : first + per_batch]:
                record = Record(curves={name: rng.random(episodes) for name in CURVES})
                record.metrics = [Metric(name, float(rng.random()), record.logged_at, 0) for name in SUMMARY]
                records[ids[i]] = record
            tracker.finish(records)
        ended = time.perf_counter() - start
        rows = jobs * (len(CURVES) * episodes + len(SUMMARY))
        raw = raw_inserts(Path(folder) / "mlflow.db", jobs, episodes, per_batch, order, ids)
    return {"jobs": jobs, "rows": rows, "open": opened, "end": ended, "raw": raw}


def raw_inserts(store: Path, jobs: int, episodes: int, per_batch: int, order: np.ndarray, ids: list[str]) -> float:
    """Seconds for sqlite's executemany of the same rows, a transaction per batch, into a new database with the
    store's metrics table and indexes and the store's pragmas (``src.tracking.sqlstore``)."""
    from src.tracking.sqlstore import SQLITE_CACHE_KIB, SQLITE_CHECKPOINT_PAGES

    schema = sqlite3.connect(store).execute("SELECT sql FROM sqlite_master WHERE tbl_name = 'metrics' AND sql NOT NULL")
    statements = [sql.replace(", \n\tFOREIGN KEY(run_uuid) REFERENCES runs (run_uuid)", "") for (sql,) in schema]
    connection = sqlite3.connect(store.with_name("raw.db"))
    for pragma in ("journal_mode=WAL", "synchronous=NORMAL", f"cache_size=-{SQLITE_CACHE_KIB}",
                   f"wal_autocheckpoint={SQLITE_CHECKPOINT_PAGES}"):  # fmt: skip
        connection.execute(f"PRAGMA {pragma}")
    for sql in statements:
        connection.execute(sql)
    rng = np.random.default_rng(1)
    insert = "INSERT INTO metrics (key, value, timestamp, step, is_nan, run_uuid) VALUES (?, ?, ?, ?, ?, ?)"
    start = time.perf_counter()
    for first in range(0, jobs, per_batch):
        now = int(time.time() * 1000)
        rows = [
            (name, value, now, step, False, ids[i])
            for i in order[first : first + per_batch]
            for name in CURVES + SUMMARY
            for step, value in enumerate(rng.random(episodes if name in CURVES else 1).tolist(), start=1)
        ]
        with connection:
            connection.executemany(insert, rows)
    return time.perf_counter() - start


def run_all(root: Path, jobs: int, episodes: int, per_batch: int) -> dict:
    command = [sys.executable, "benchmarks/recording.py", "--measure", "--jobs", str(jobs), "--episodes",
               str(episodes), "--per-batch", str(per_batch)]  # fmt: skip
    out = subprocess.run(command, cwd=root, capture_output=True, text=True, env={"PYTHONPATH": str(root),
                         "PATH": "/usr/bin:/bin"})  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--jobs", type=int, default=7600)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--per-batch", type=int, default=64)
    parser.add_argument("--against", help="a git ref to measure first in the same run")
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)  # in this process
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.jobs, args.episodes, args.per_batch)))
        return
    sides = []
    if args.against:
        with checkout(args.against) as root:
            shutil.copy(__file__, root / "benchmarks" / "recording.py")
            sides.append((args.against, run_all(root, args.jobs, args.episodes, args.per_batch)))
    sides.append(("this checkout", run_all(ROOT, args.jobs, args.episodes, args.per_batch)))
    for name, r in sides:
        rows = r["rows"]
        print(
            f"{name}: {r['jobs']} runs, {rows:,} metric rows: open {r['open']:.1f}s; end {r['end']:.1f}s "
            f"({rows / r['end']:,.0f} rows/s); sqlite's executemany alone {r['raw']:.1f}s ({rows / r['raw']:,.0f} "
            f"rows/s): recording takes {r['end'] / r['raw']:.2f}x the raw inserts"
        )


if __name__ == "__main__":
    main()
