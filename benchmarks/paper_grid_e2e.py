"""The paper's full grid end to end, ``python -m src.train experiment=paper_grid``, against Hydra's basic
launcher on a slice of the grid, in the same run. Each uses a fresh temporary MLflow store.

    python benchmarks/paper_grid_e2e.py [--slice-seeds 2]

Prints the wall time and its breakdown (compose / open runs / train / log and job dirs / aggregate), parsed from the
command's own log lines, then the basic launcher's time per job and its estimate for the 760 jobs.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(arguments: list[str], store: Path) -> tuple[float, str]:
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{store / 'mlflow.db'}"}
    command = [sys.executable, "-m", "src.train", *arguments, f"hydra.sweep.dir={store / 'multirun'}"]
    start = time.perf_counter()
    out = subprocess.run(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise SystemExit(out.stdout[-3000:])
    return wall, out.stdout


def stamp(line: str) -> float:
    h, m, s = re.search(r"\[\d{4}-\d\d-\d\d (\d\d):(\d\d):(\d\d,\d+)\]", line).groups()
    return int(h) * 3600 + int(m) * 60 + float(s.replace(",", "."))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--slice-seeds", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        wall, log = run(["experiment=paper_grid"], Path(folder) / "population")
    lines = log.splitlines()
    first = next(line for line in lines if "] sweep " in line)
    launch = next(line for line in lines if "Launching" in line)
    workers = [
        re.search(r"in ([\d.]+)s: opening runs ([\d.]+)s, training ([\d.]+)s, logging and finishing jobs ([\d.]+)s", x)
        for x in lines
        if "worker" in x and "jobs in" in x
    ]
    train_log = next(re.search(r"logged and finished in ([\d.]+)s", x) for x in lines if "and finished in" in x)
    report = next(re.search(r"jobs in ([\d.]+)s ->", x) for x in lines if "report of sweep" in x)
    compose = stamp(launch) - stamp(first)
    opening = max(float(w.group(2)) for w in workers)
    training = max(float(w.group(3)) for w in workers)
    logging_time = max(float(w.group(4)) for w in workers)
    startup = wall - (stamp(lines[-1]) - stamp(first))
    print(
        f"population launcher  jobs=760 wall={wall:.1f}s startup={startup:.1f}s "
        f"compose={compose:.1f}s train_log_finish={float(train_log.group(1)):.1f}s "
        f"(per worker: open_runs={opening:.1f}s train={training:.1f}s log_and_job_dirs={logging_time:.1f}s) "
        f"aggregate={float(report.group(1)):.1f}s"
    )
    slice_jobs = 2 * 2 * args.slice_seeds
    with tempfile.TemporaryDirectory() as folder:
        slice_wall, _ = run(
            [
                "-m",
                "hydra/launcher=basic",
                "replay.capacity=450,500",
                "agent.batch_size=10,150",
                f"seed=range({args.slice_seeds})",
                "mlflow.log_curve_png=false",
            ],
            Path(folder) / "basic",
        )
    print(
        f"basic launcher       jobs={slice_jobs} wall={slice_wall:.1f}s per_job={slice_wall / slice_jobs:.2f}s "
        f"grid_estimate={760 * slice_wall / slice_jobs:.0f}s"
    )
    print(f"ratio basic/population for the grid: {760 * slice_wall / slice_jobs / wall:.1f}x")


if __name__ == "__main__":
    main()
