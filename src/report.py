"""``python -m src.report [key=value ...]``: the stability report of a sweep, or of runs another tool trained
(``src.sweep.report``, ``src.sources``).

    python -m src.report [sweep_id=ID] [out=DIR] [mlflow.experiment=NAME] [mlflow.tracking_uri=URI]
    python -m src.report source.kind=monitor source.path=RUNS [source.pattern=REGEX] [curves.env_id=ID] ...
    python -m src.report source.kind=mlflow source.experiment=NAME [source.metric=KEY] [curves.axis=steps] ...

The keys are ``conf/report.yaml``'s. Without ``source.kind`` the latest sweep of the experiment (or ``sweep_id``)
is reported. Another tool's runs are reported as a run of kind ``report`` in ``mlflow.experiment``, with a setup run
per setup as its child, and a file source's runs imported under their setups (once: the same files again add
nothing). Every input is read and checked before anything is written. docs/your_own_runs.md has the commands.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.analysis.aligned import MIN_FRACTION, align, bounds, left_out_by_level, report_curves
from src.cli import run_command
from src.config.location import CONFIG_PATH
from src.sources.curves import SourceError
from src.sources.read import SourceSpec, read
from src.sweep import report, report_foreign
from src.tracking.connection import client_for, store_uri
from src.tracking.runs import Tracker
from src.tracking.sweep_runs import find_sweep

log = logging.getLogger(__name__)


def report_source(cfg: DictConfig) -> Path:
    """Read, align and bound the source's curves (raising SourceError before anything is written), then write the
    report as MLflow runs (``src.sweep.report_foreign``: importing file sources' runs unless
    ``source.import_runs=false``) and files; its folder."""
    uri, source = store_uri(cfg.mlflow), cfg.source
    spec = SourceSpec(
        source.kind,
        path=[source.path] if isinstance(source.path, str) else list(source.path),
        experiment=source.experiment or cfg.mlflow.experiment,
        runs=list(source.runs),
        filter=source.filter,
        metric=source.metric,
        seed=source.seed,
        setup=list(source.setup),
        pattern=source.pattern,
        run_column=source.run_column,
        step_column=source.step_column,
    )
    curves = read(spec, client_for(uri) if source.kind == "mlflow" else None)
    min_fraction = MIN_FRACTION if cfg.curves.min_fraction is None else cfg.curves.min_fraction
    aligned = align(curves, cfg.curves.axis or curves.axis, cfg.curves.points, min_fraction)
    biased = left_out_by_level(curves, aligned.skipped)
    if biased and cfg.curves.min_fraction is None:
        remedy = (
            "align on curves.axis=steps where the runs trained for a number of steps, or set"
            if aligned.x.steps is None
            else "give the runs the same budget, or set"
        )
        raise SourceError(
            f"runs left out for being short bias a comparison ({'; '.join(biased)}): {remedy} curves.min_fraction "
            "(0 keeps every run of at least 2 points) to report anyway, with the bias stated"
        )
    found_bounds = bounds(curves, cfg.curves.r_min, cfg.curves.r_max, cfg.curves.env_id)
    folder = Path(cfg.out) / "report"
    margins = {str(k): float(v) for k, v in cfg.margins.items()}
    tracker = Tracker(uri, cfg.mlflow.experiment)
    with tracker.ending_open_runs():
        write = functools.partial(report_curves, curves, aligned, found_bounds, folder, margins)
        report_foreign(tracker, curves, write, folder, import_files=source.kind != "mlflow" and source.import_runs)
    return folder


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="report")
def app(cfg: DictConfig) -> None:
    if cfg.source.kind is None:
        tracker = Tracker(store_uri(cfg.mlflow), cfg.mlflow.experiment)
        sweep = find_sweep(tracker, cfg.sweep_id)
        with tracker.ending_open_runs():
            report(tracker, sweep, str(cfg.out), margins=cfg.margins)
        folder = Path(cfg.out) / "report"
    else:
        folder = report_source(cfg)
    print((folder / "report.md").read_text())


def main() -> None:
    """The command: Hydra's app, an expected failure as one message (``src.cli``)."""
    run_command(app)


if __name__ == "__main__":
    main()
