"""``hydra/launcher=population``: train a sweep's jobs as populations, in lockstep, in a few processes.

When the task function offers a batched path (``src.execution.batch``), the launcher hands it
every job at once with a backend and keeps Hydra's per-job contract through hooks: each job
gets its output dir with the ``.hydra`` configs and ``on_job_start`` as its population part
starts (in a worker process, whose training depends on nothing these hooks do), and its ``JobReturn`` and
``on_job_end`` once its run is recorded, all in this process. The batched path gets the sweep the jobs join
(from the sweep callback) and, while an Optuna study's trials train, its pruning plan (``pruning``, set by the
study's sweeper). Any other task function runs one job at a time, through Hydra's own ``run_job``.
"""

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn, configure_log, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict

from hydra_plugins.ddqn_stability._compose import FastSweepComposer, install
from hydra_plugins.ddqn_stability._jobs import HydraJobs
from src.analysis.study import PruningPlan
from src.execution.backends import Backend, LocalBackend
from src.execution.batch import SetupJobs, batch_of, group_by_setup, interpolates_seed, seed_override
from src.execution.garbage_collector import objects_set_aside
from src.sweep import sweep_of

log = logging.getLogger(__name__)


@dataclass
class RayConf:
    address: str | None = None  # null: a local Ray with `workers` CPUs; auto or ray://host:port: a running cluster


@dataclass
class PopulationLauncherConf:
    _target_: str = "hydra_plugins.ddqn_stability.launcher.PopulationLauncher"
    workers: int = 2  # worker processes (local), or CPUs of a local Ray
    population_size: int = 0  # agents trained together at most (0: all); each run is recorded when its agent finishes
    start_method: str = "fork"  # of the local worker processes: fork, spawn or forkserver
    backend: str = "local"  # local (processes of this host) or ray (tasks on a Ray cluster: pip install '.[ray]')
    ray: RayConf = field(default_factory=RayConf)


ConfigStore.instance().store(group="hydra/launcher", name="population", node=PopulationLauncherConf)


class PopulationLauncher(Launcher):
    def __init__(
        self,
        workers: int = 2,
        population_size: int = 0,
        start_method: str = "fork",
        backend: str = "local",
        ray: DictConfig | None = None,
    ) -> None:
        if backend == "ray":
            from src.execution.ray_backend import RayBackend  # Ray is an optional extra

            self.backend: Backend = RayBackend(workers, (ray or {}).get("address"))
        elif backend == "local":
            self.backend = LocalBackend(workers, start_method)
        else:
            raise ValueError(f"hydra.launcher.backend must be local or ray, got {backend!r}")
        self.population_size = population_size
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.task_function: TaskFunction | None = None
        self.composer: FastSweepComposer | None = None
        self.pruning: PruningPlan | None = None  # the study's plan for the trials of the next launch

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function
        self.composer = install(hydra_context.config_loader)  # fast job composition, for the sweeper's checks too

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        """The jobs' returns. A batched task function gets the jobs as setups, each composed once; the configs
        alive until the batch ends are left out of the garbage collector's passes meanwhile
        (``src.execution.garbage_collector``)."""
        assert self.config is not None and self.hydra_context is not None and self.task_function is not None
        assert self.composer is not None
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        batch_task = batch_of(self.task_function)
        if batch_task is None:
            log.info("Launching %d jobs one at a time (the task function offers no batched path)", len(job_overrides))
            return [self._run_job(list(o), idx) for idx, o in enumerate(job_overrides, start=initial_job_idx)]
        start = time.perf_counter()
        with objects_set_aside():
            setups = self._setups(job_overrides, initial_job_idx)
            log.info(
                "Launching %d jobs (%d setups, composed in %.1fs) as populations of %s agents on %s(%d workers)",
                len(job_overrides),
                len(setups),
                time.perf_counter() - start,
                self.population_size or "all",
                type(self.backend).__name__,
                self.backend.workers,
            )
            start = time.perf_counter()
            hooks = HydraJobs(
                self.hydra_context, self.task_function, setups, initial_job_idx, self.composer.override_dirname
            )
            sweep = sweep_of(self.hydra_context.callbacks)
            batch_task(setups, hooks, self.backend, self.population_size, sweep, self.pruning)
            log.info("%d jobs trained, recorded and ended in %.1fs", len(job_overrides), time.perf_counter() - start)
            return hooks.returns()

    def _compose(self, overrides: list[str], idx: int) -> DictConfig:
        assert self.config is not None and self.composer is not None
        config = self.composer.take(self.config, overrides)
        with open_dict(config):
            config.hydra.job.id = idx
            config.hydra.job.num = idx
        return config

    def _setups(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> list[SetupJobs]:
        """The jobs as setups (``group_by_setup``), each composed once, as its first job; a setup whose other keys
        interpolate the seed is a setup per job."""
        setups = []
        for indices in group_by_setup(job_overrides):
            overrides = [list(job_overrides[i]) for i in indices]
            config = self._compose(overrides[0], initial_job_idx + indices[0])
            if len(indices) > 1 and interpolates_seed(config):
                setups += [
                    SetupJobs.alone(self._compose(o, initial_job_idx + i), i)
                    for i, o in zip(indices, overrides, strict=True)
                ]
                continue
            seeds = [seed_override(o) for o in overrides] if len(indices) > 1 else [config.seed]  # alone: its own
            setups.append(SetupJobs(config, indices, seeds, overrides))
        return setups

    def _run_job(self, overrides: list[str], idx: int) -> JobReturn:
        assert self.hydra_context is not None and self.task_function is not None
        return run_job(
            hydra_context=self.hydra_context,
            task_function=self.task_function,
            config=self._compose(overrides, idx),
            job_dir_key="hydra.sweep.dir",
            job_subdir_key="hydra.sweep.subdir",
        )
