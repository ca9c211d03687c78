"""The stability report of a sweep, or of runs another tool trained (``src.analysis.report``, ``src.sources``).

    python -m src.report [--sweep-id ID] [--experiment NAME] [--tracking-uri URI] [--out DIR]
    python -m src.report --source mlflow --experiment NAME [--metric KEY] [--axis episodes|steps] [--seed-key K] ...
    python -m src.report --source monitor|tensorboard|table --path PATH... [--pattern REGEX] [--env-id ID] ...

Without ``--source`` the latest sweep of the experiment (or ``--sweep-id``) is reported. With a file source the
runs are first imported into ``--experiment`` (once: a second import of the same files adds nothing). Every
input is read and checked before anything is written. docs/your_own_runs.md has the commands for each source.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from src.analysis.aligned import align, bounds, report_curves
from src.analysis.report import find_sweep, report
from src.sources.curves import DEFAULT_PATTERN, SourceError
from src.sources.imports import import_runs
from src.sources.read import SourceSpec, read
from src.tracking.runs import Tracker, client_for, tracking_uri, ui_link

log = logging.getLogger(__name__)


def arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sweep-id")
    parser.add_argument("--experiment", default="ddqn-stability", help="read (source mlflow) or import into")
    parser.add_argument("--tracking-uri")
    parser.add_argument("--out", default=".")
    parser.add_argument("--source", help="mlflow, monitor, tensorboard or table (default: this project's sweep)")
    parser.add_argument("--path", nargs="+", default=[], help="the source's files or folders")
    parser.add_argument("--runs", nargs="+", default=[], help="source mlflow: run ids (default: the experiment's)")
    parser.add_argument("--filter", default="", help="source mlflow: an MLflow search filter")
    parser.add_argument("--metric", help="the curve: a metric, TensorBoard tag or table column")
    parser.add_argument("--axis", default="episodes", help="episodes (points in order) or steps (logged steps)")
    parser.add_argument("--seed-key", default="seed", help="the param, tag, column or pattern group of the seed")
    parser.add_argument("--setup", nargs="+", default=[], help="the params that define a setup (default: all)")
    parser.add_argument("--pattern", default=DEFAULT_PATTERN, help="folder sources: a regex with named groups")
    parser.add_argument("--run-column", default="run", help="source table: the run's column")
    parser.add_argument("--step-column", default="step", help="source table: the step's column")
    parser.add_argument("--r-min", type=float, help="the return bounds (default: the env's, see --env-id)")
    parser.add_argument("--r-max", type=float)
    parser.add_argument("--env-id", help="the env whose return bounds apply (default: the runs' env.id)")
    parser.add_argument("--points", type=int, help="axis steps: grid points (default: the fewest a run has)")
    parser.add_argument("--min-fraction", type=float, default=0.5, help="shorter runs than this x the median: left out")
    parser.add_argument("--no-import", action="store_true", help="file sources: report without importing")
    return parser.parse_args()


def report_source(args: argparse.Namespace) -> Path:
    """Read, align and bound the source's curves (raising SourceError before anything is written), import them
    (file sources), then write the report; its folder."""
    uri = tracking_uri(args.tracking_uri)
    spec = SourceSpec(
        args.source,
        path=args.path,
        experiment=args.experiment,
        runs=args.runs,
        filter=args.filter,
        metric=args.metric,
        seed=args.seed_key,
        setup=args.setup,
        pattern=args.pattern,
        run_column=args.run_column,
        step_column=args.step_column,
    )
    curves = read(spec, client_for(uri) if args.source == "mlflow" else None)
    aligned = align(curves, args.axis, args.points, args.min_fraction)
    found_bounds = bounds(curves, args.r_min, args.r_max, args.env_id)
    if args.source != "mlflow" and not args.no_import:
        tracker = Tracker(uri, args.experiment)
        with tracker.ending_open_runs():
            new, held = import_runs(tracker, curves)
        log.info(
            "imported %d runs (%d held already); in MLflow's UI: %s",
            len(new),
            held,
            ui_link(uri, tracker.experiment_id),
        )
    folder = Path(args.out) / "report"
    report_curves(curves, aligned, found_bounds, folder)
    return folder


def main() -> None:
    args = arguments()
    if args.source is None:
        tracker = Tracker(tracking_uri(args.tracking_uri), args.experiment)
        sweep = find_sweep(tracker, args.sweep_id)
        with tracker.ending_open_runs():
            report(tracker, sweep, args.out)
        folder = Path(args.out) / "report"
    else:
        try:
            folder = report_source(args)
        except SourceError as error:
            raise SystemExit(f"error: {error}") from None
    print((folder / "report.md").read_text())


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main()
