"""Wall time of importing and reporting SB3 Monitor runs: the whole command (start-up included, a fresh MLflow
store each time), best of ``--repeats``, and its CPU time (user + system: on a shared machine the wall time
mostly measures the others' load); then its parts' wall times, in process: read, align, import, report.

    python -m examples.sb3_dqn RUNS --steps 200000 --episodes 1000 --lr 0.00001 0.0001   # 6 runs x 1,000 episodes
    python benchmarks/import_report.py RUNS/monitor [--repeats 3]

The command is new with issue 24, so there is no baseline commit to run ``--against``.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import ROOT  # noqa: E402
from src.analysis.aligned import align, bounds, report_curves  # noqa: E402
from src.sources.imports import import_runs  # noqa: E402
from src.sources.read import SourceSpec, read  # noqa: E402
from src.tracking.runs import Tracker

PATTERN = r"lr=(?P<lr>[^/]+)/seed(?P<seed>\d+)$"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("monitor", type=Path, help="a folder of SB3 Monitor run folders, lr=<lr>/seed<seed>")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    walls, cpus = [], []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as folder:
            command = [sys.executable, "-m", "src.report", "source.kind=monitor", f"source.path={args.monitor}"]
            command += [f"source.pattern='{PATTERN}'", "curves.env_id=CartPole-v1", f"out={folder}"]
            command += [f"mlflow.tracking_uri=sqlite:///{folder}/mlruns/mlflow.db", "mlflow.experiment=sb3"]
            start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run(command, cwd=ROOT, check=True, capture_output=True)
            walls.append(time.perf_counter() - start)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    with tempfile.TemporaryDirectory() as folder:
        parts, start = {}, time.perf_counter()
        tracker = Tracker(f"sqlite:///{folder}/mlruns/mlflow.db", "sb3")
        parts["open the store"] = time.perf_counter() - start
        start = time.perf_counter()
        curves = read(SourceSpec("monitor", path=[str(args.monitor)], pattern=PATTERN))
        parts["read"] = time.perf_counter() - start
        start = time.perf_counter()
        aligned = align(curves, curves.axis)
        found = bounds(curves, None, None, "CartPole-v1")
        parts["align"] = time.perf_counter() - start
        start = time.perf_counter()
        import_runs(tracker, curves)
        parts["import"] = time.perf_counter() - start
        start = time.perf_counter()
        report_curves(curves, aligned, found, Path(folder) / "report")
        parts["report"] = time.perf_counter() - start
    runs, episodes = curves.table["run"].nunique(), len(curves.table)
    print(f"{runs} runs, {episodes} episodes; the command, best of {args.repeats}: wall {min(walls):.1f}s", end=" ")
    listed = ", ".join(f"{w:.1f}" for w in walls), ", ".join(f"{c:.1f}" for c in cpus)
    print(f"(all: {listed[0]}), CPU {min(cpus):.1f}s (all: {listed[1]})")
    print("in process: " + ", ".join(f"{name} {seconds:.2f}s" for name, seconds in parts.items()))


if __name__ == "__main__":
    main()
