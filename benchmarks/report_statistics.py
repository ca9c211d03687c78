"""The report's statistics at many seeds: every verdict with its replication probability and seeds needed
(``src.analysis.tables.assess``) on a paper-shaped job table, its wall time and peak memory.

    python benchmarks/report_statistics.py [--seeds 10,100] [--episodes 50] [--against REF]

The job table is made here, not trained: 19 capacities x 4 minibatch sizes x the seeds, each run a noisy rising
curve with a part shared by the seed's runs (common random numbers), so that only the statistics are timed. Each
size is measured in its own process (its peak resident memory is its own). ``--against REF`` measures commit REF
the same way first (a temporary git worktree), in the same run.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks.checkouts import ROOT, checkout  # noqa: E402

CAPACITIES = range(50, 1000, 50)
BATCHES = (10, 50, 100, 150)


def job_table(seeds: int, episodes: int) -> pd.DataFrame:
    """A paper-shaped job table: a logistic rise whose time depends on the seed and the minibatch, plus noise."""
    rng = np.random.default_rng(0)
    common = rng.normal(size=seeds)
    rows = []
    for capacity in CAPACITIES:
        for batch in BATCHES:
            for seed in range(seeds):
                rise = 20 + 4 * common[seed] + batch / 20 + 3 * rng.normal()
                curve = 200 / (1 + np.exp(-(np.arange(episodes) - rise) / 4)) + rng.normal(0, 10 + batch / 10, episodes)
                params = {"replay.capacity": str(capacity), "agent.batch_size": str(batch)}
                rows.append({"run_id": f"{capacity}-{batch}-{seed}", "setup": f"cap{capacity}-b{batch}", "seed": seed,
                             "params": params, "returns": np.clip(curve, 0, 200), "diverged": False})  # fmt: skip
    return pd.DataFrame(rows)


def measure(seeds: int, episodes: int) -> dict:
    """In this process: assess the table once; wall time, peak resident memory and the number of verdicts."""
    from src.analysis.tables import assess

    jobs = job_table(seeds, episodes)
    start = time.perf_counter()
    found = assess(jobs, 0.0, 200.0)
    wall = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"seeds": seeds, "wall": wall, "peak_mb": peak, "verdicts": len(found)}


def run_all(root: Path, sizes: list[int], episodes: int) -> list[dict]:
    """Each size in its own process, with the code of ``root``."""
    found = []
    for seeds in sizes:
        command = [
            sys.executable,
            "benchmarks/report_statistics.py",
            "--measure",
            str(seeds),
            "--episodes",
            str(episodes),
        ]
        out = subprocess.run(command, cwd=root, capture_output=True, text=True, env={"PYTHONPATH": str(root),
                             "PATH": "/usr/bin:/bin"})  # fmt: skip
        if out.returncode != 0:
            raise SystemExit(out.stderr[-3000:])
        found.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="10,100", help="comma-separated numbers of seeds")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--against", help="a git ref to measure first in the same run")
    parser.add_argument("--measure", type=int, help=argparse.SUPPRESS)  # one size, in this process
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.measure, args.episodes)))
        return
    sizes = [int(s) for s in args.seeds.split(",")]
    sides = []
    if args.against:
        with checkout(args.against) as root:
            shutil.copy(__file__, root / "benchmarks" / "report_statistics.py")
            sides.append((args.against, run_all(root, sizes, args.episodes)))
    sides.append(("this checkout", run_all(ROOT, sizes, args.episodes)))
    for name, found in sides:
        for r in found:
            print(
                f"{name}: seeds={r['seeds']} verdicts={r['verdicts']} wall={r['wall']:.1f}s peak_mb={r['peak_mb']:.0f}"
            )


if __name__ == "__main__":
    main()
