"""``python -m src.report [key=value ...]``: the stability report of a sweep, or of learning curves from another
tool (``src.analysis.report``).

    python -m src.report [sweep_id=ID] [out=DIR] [mlflow.experiment=NAME] [mlflow.tracking_uri=URI]
    python -m src.report curves.csv=curves.csv [curves.r_min=0 curves.r_max=200] [out=DIR]

The keys are ``conf/report.yaml``'s. Without ``sweep_id`` the latest sweep of the experiment is reported.
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.analysis.report import analyze, csv_jobs, find_sweep, report, write_outputs
from src.config.location import CONFIG_PATH
from src.tracking.runs import Tracker, tracking_uri


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="report")
def main(cfg: DictConfig) -> None:
    out = Path(cfg.out)
    if cfg.curves.csv:
        jobs = csv_jobs(cfg.curves.csv)
        table = analyze(jobs, cfg.curves.r_min, cfg.curves.r_max)
        write_outputs(table, jobs, out / "report", cfg.curves.r_min, cfg.curves.r_max)
    else:
        tracker = Tracker(tracking_uri(cfg.mlflow.tracking_uri), cfg.mlflow.experiment)
        sweep = find_sweep(tracker, cfg.sweep_id)
        with tracker.ending_open_runs():
            report(tracker, sweep, str(out))
    print((out / "report" / "report.md").read_text())


if __name__ == "__main__":
    main()
