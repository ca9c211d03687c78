"""Entry point: ``python -m src.train`` trains Double DQN and tracks it in MLflow.

The Hydra app, thin: one job is ``train(cfg)``; the population launcher hands a whole sweep to the driver's
batched path (``src.execution.driver.train_jobs``), and Hydra's own launchers run each job alone, in its sweep.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from src.cli import run_command
from src.config.location import CONFIG_PATH
from src.execution.backends import LocalBackend
from src.execution.batch import JobOutcome, NoHooks, SetupJobs, batched
from src.execution.driver import train_jobs
from src.execution.garbage_collector import skip_last_pass
from src.sweep import job_sweep
from src.tracking.sweep_runs import Sweep


def train(cfg: DictConfig, sweep: Sweep | None = None) -> JobOutcome:
    """Validate, train one agent, log it as one MLflow run (a job of ``sweep``); return its outcome."""
    hooks = NoHooks()
    train_jobs([SetupJobs.alone(cfg)], hooks, LocalBackend(workers=1), sweep=sweep)
    return hooks.values[0]


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="train")
@batched(train_jobs)
def run(cfg: DictConfig) -> JobOutcome:
    outcome = train(cfg, job_sweep())
    print(" ".join(f"{k}={v:.4f}" for k, v in outcome.summary.items()))
    return outcome


def main() -> None:
    """The command (``python -m src.train``, ``ddqn-stability``): Hydra's app, an expected failure as one message
    (``src.cli``), then the process ends."""
    try:
        run_command(run)
    finally:
        skip_last_pass()


if __name__ == "__main__":
    main()
