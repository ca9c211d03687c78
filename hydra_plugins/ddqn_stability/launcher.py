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
from omegaconf import DictConfig, open_dict

from hydra_plugins.ddqn_stability.compose import install

log = logging.getLogger(__name__)


@dataclass
class PopulationLauncherConf:
    _target_: str = "hydra_plugins.ddqn_stability.launcher.PopulationLauncher"
    workers: int = 2  # processes per population
    population_size: int = 0  # agents trained together at most (0: all); each run is logged when its agent finishes


ConfigStore.instance().store(group="hydra/launcher", name="population", node=PopulationLauncherConf)


class PopulationLauncher(Launcher):
    def __init__(self, workers: int = 2, population_size: int = 0) -> None:
        self.workers, self.population_size = workers, population_size
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.task_function: TaskFunction | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function
        install(hydra_context.config_loader)  # fast job composition, for the sweeper's checks too

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from src.train import train_jobs

        setup_globals()
        assert self.config is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        configs = []
        for idx, overrides in enumerate(job_overrides, start=initial_job_idx):
            config = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(config):
                config.hydra.job.id = idx
                config.hydra.job.num = idx
            configs.append(config)
        log.info(
            "Launching %d jobs as populations of %s agents in %d processes (composed in %.1fs)",
            len(configs),
            f"up to {self.population_size}" if self.population_size else "all",
            self.workers,
            time.perf_counter() - start,
        )

        def finish_job(i: int, summary: dict[str, float]) -> JobReturn:
            """Hydra's part of a job, once it is trained and logged: its output dir, .hydra configs,
            callbacks and JobReturn. It runs in the worker process that trained the job, so the
            callbacks run there, as with the joblib launcher. Logging stays the sweep's: a job's own
            log would hold nothing, since its agent trained in a population."""
            overrides = " ".join(filter_overrides(configs[i].hydra.overrides.task))
            log.debug("\t#%s : %s", configs[i].hydra.job.num, overrides)
            return run_job(
                hydra_context=self.hydra_context,
                task_function=lambda _cfg: summary,
                config=configs[i],
                job_dir_key="hydra.sweep.dir",
                job_subdir_key="hydra.sweep.subdir",
                configure_logging=False,
            )

        start = time.perf_counter()
        returns = train_jobs(configs, self.workers, self.population_size, _Progress(len(configs)), finish_job)
        log.info("%d jobs trained, logged and finished in %.1fs", len(configs), time.perf_counter() - start)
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
