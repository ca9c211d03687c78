"""The paper's full grid end to end, ``python -m src.train experiment=paper_grid`` (760 jobs, a fresh MLflow store),
on this checkout and, with ``--against REF``, on commit REF in the same run; and Hydra's basic launcher on a slice
of the grid. Checks that every job's run holds its 50 per-episode returns and that every job has its output dir.

    python benchmarks/paper_grid_e2e.py [--against 8eb8f8c] [--slice-seeds 2]

Prints one line per run (wall time; for this checkout its breakdown from the command's own log lines).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import ROOT, checkout, run_train  # noqa: E402
from src.tracking.runs import client_for, search_all  # noqa: E402
from src.tracking.schema import RunKind, runs_filter  # noqa: E402
from src.tracking.sqlstore import metric_curves  # noqa: E402


def stamp(line: str) -> float:
    h, m, s = re.search(r"\[\d{4}-\d\d-\d\d (\d\d):(\d\d):(\d\d,\d+)\]", line).groups()
    return int(h) * 3600 + int(m) * 60 + float(s.replace(",", "."))


def check(store: Path, jobs: int, episodes: int) -> str:
    """What the sweep left: finished job runs with all their per-episode returns, and job output dirs."""
    client = client_for(f"sqlite:///{store / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    runs = search_all(client, experiment, runs_filter(RunKind.JOB, status="FINISHED"))
    curves = metric_curves(client, [r.info.run_id for r in runs], "episode_return")
    complete = sum(len(points) == episodes for points in curves.values())
    dirs = len(list((store / "multirun").glob("*/.hydra/config.yaml")))
    if not (len(runs) == complete == dirs == jobs):
        raise SystemExit(f"incomplete sweep: {len(runs)} finished runs, {complete} full curves, {dirs} job dirs")
    return f"runs={len(runs)} curves={complete}x{episodes} job_dirs={dirs}"


def breakdown(log: str, wall: float) -> str:
    lines = log.splitlines()
    first = next(line for line in lines if "] sweep " in line)
    launch = next(line for line in lines if "Launching" in line)
    pattern = r"opening runs ([\d.]+)s, .* ([\d.]+)s \(recording and job ends ([\d.]+)s\)"
    jobs = next(re.search(pattern, x) for x in lines if "opening runs" in x)
    report = next(re.search(r"jobs in ([\d.]+)s ->", x) for x in lines if "report of sweep" in x)
    startup = wall - (stamp(lines[-1]) - stamp(first))
    return (
        f"startup={startup:.1f}s compose={stamp(launch) - stamp(first):.1f}s open_runs={jobs.group(1)}s "
        f"job_starts_train_record={jobs.group(2)}s (recording_and_job_ends={jobs.group(3)}s) report={report.group(1)}s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--against", help="a git ref to measure in the same run, e.g. the main this change left")
    parser.add_argument("--slice-seeds", type=int, default=2)
    args = parser.parse_args()
    walls = {}
    for ref in ([args.against] if args.against else []) + [None]:
        name = ref or "this checkout"
        with checkout(ref) as root, tempfile.TemporaryDirectory() as folder:
            wall, log = run_train(root, ["experiment=paper_grid"], Path(folder))
            walls[name] = wall
            detail = breakdown(log, wall) if ref is None else ""
            print(f"{name:<16} jobs=760 wall={wall:.1f}s {check(Path(folder), 760, 50)} {detail}")
    if args.against:
        print(f"speed-up against {args.against}: {walls[args.against] / walls['this checkout']:.2f}x")
    slice_jobs = 2 * 2 * args.slice_seeds
    with tempfile.TemporaryDirectory() as folder:
        slice_args = ["-m", "hydra/launcher=basic", "replay.capacity=450,500", "agent.batch_size=10,150",
                      f"seed=range({args.slice_seeds})", "mlflow.log_curve_png=false"]  # fmt: skip
        slice_wall, _ = run_train(ROOT, slice_args, Path(folder))
    estimate = 760 * slice_wall / slice_jobs
    print(
        f"basic launcher   jobs={slice_jobs} wall={slice_wall:.1f}s per_job={slice_wall / slice_jobs:.2f}s "
        f"grid_estimate={estimate:.0f}s ({estimate / walls['this checkout']:.0f}x this checkout)"
    )


if __name__ == "__main__":
    main()
