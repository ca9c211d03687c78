"""``hydra/launcher=population``: train a sweep's jobs as populations, in lockstep, in a few processes.

Each job still gets what Hydra gives it: its output dir with the ``.hydra`` configs,
its callbacks and a ``JobReturn`` holding the task's return value (the job's summary).
"""

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

from hydra_plugins.ddqn_stability.compose import compose_sweep_jobs

log = logging.getLogger(__name__)


@dataclass
class PopulationLauncherConf:
    _target_: str = "hydra_plugins.ddqn_stability.launcher.PopulationLauncher"
    workers: int = 2  # processes per population
    population_size: int = 400  # agents trained together; their runs are logged when they finish


ConfigStore.instance().store(group="hydra/launcher", name="population", node=PopulationLauncherConf)


class PopulationLauncher(Launcher):
    def __init__(self, workers: int = 2, population_size: int = 400) -> None:
        self.workers, self.population_size = workers, population_size
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.task_function: TaskFunction | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from src.train import train_jobs

        setup_globals()
        assert self.config is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        configs = compose_sweep_jobs(self.hydra_context.config_loader, self.config, job_overrides, initial_job_idx)
        log.info(
            "Launching %d jobs as populations of up to %d agents in %d processes (composed in %.1fs)",
            len(configs),
            self.population_size,
            self.workers,
            time.perf_counter() - start,
        )
        progress = _Progress(len(configs))
        summaries = train_jobs(configs, self.workers, self.population_size, progress)
        returns = []
        for sweep_config, summary in zip(configs, summaries, strict=True):
            log.debug(
                "\t#%s : %s", sweep_config.hydra.job.num, " ".join(filter_overrides(sweep_config.hydra.overrides.task))
            )
            returns.append(
                run_job(
                    hydra_context=self.hydra_context,
                    task_function=lambda _cfg, summary=summary: summary,
                    config=sweep_config,
                    job_dir_key="hydra.sweep.dir",
                    job_subdir_key="hydra.sweep.subdir",
                )
            )
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        return returns


class _Progress:
    """Logs agents finished / total with an ETA, at most every 2 seconds."""

    def __init__(self, jobs: int) -> None:
        self.jobs, self.done_before, self.start, self.last = jobs, 0, time.perf_counter(), 0.0

    def __call__(self, finished: int, total: int) -> None:
        now = time.perf_counter()
        if now - self.last < 2 and finished < total:
            return
        self.last = now
        elapsed = now - self.start
        eta = elapsed / finished * (total - finished) if finished else float("nan")
        log.info(
            "agents finished %d/%d in this population (%d still running), %.0fs elapsed, ETA %.0fs",
            finished,
            total,
            total - finished,
            elapsed,
            eta,
        )
