"""The stability report of a sweep, or of learning curves from another tool (``src.analysis.report``).

    python -m src.report [--sweep-id ID] [--experiment NAME] [--tracking-uri URI] [--out DIR]

Without ``--sweep-id`` the latest sweep of the experiment is reported.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from src.analysis.report import analyze, csv_jobs, find_sweep, report, write_outputs
from src.tracking.runs import Tracker, tracking_uri


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sweep-id")
    parser.add_argument("--experiment", default="ddqn-stability")
    parser.add_argument("--tracking-uri")
    parser.add_argument(
        "--curves-csv", help="learning curves from another tool: run_id, episode, return, setup columns"
    )
    parser.add_argument("--r-min", type=float, default=0.0, help="with --curves-csv: the return bounds")
    parser.add_argument("--r-max", type=float, default=200.0)
    parser.add_argument("--out", default=".")
    args = parser.parse_args()
    if args.curves_csv:
        jobs = csv_jobs(args.curves_csv)
        table = analyze(jobs, args.r_min, args.r_max)
        write_outputs(table, jobs, Path(args.out) / "report", args.r_min, args.r_max)
    else:
        tracker = Tracker(tracking_uri(args.tracking_uri), args.experiment)
        sweep = find_sweep(tracker, args.sweep_id)
        with tracker.ending_open_runs():
            report(tracker, sweep, args.out)
    print((Path(args.out) / "report" / "report.md").read_text())


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main()
