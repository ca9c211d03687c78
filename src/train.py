"""Entry point: ``python -m src.train`` trains Double DQN and tracks it in MLflow.

``train(cfg)`` trains one job; ``train_jobs(cfgs)`` trains many as populations (the
population launcher's path). Both log one MLflow run per job; inside a sweep the runs
are children of the sweep run, and jobs already finished in it are skipped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from itertools import groupby
from typing import Any

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.core.plugins import Plugins
from mlflow.entities import RunInfo, RunStatus
from omegaconf import DictConfig, OmegaConf

from hydra_plugins.ddqn_stability.launcher import PopulationLauncher
from hydra_plugins.ddqn_stability.optuna_sweeper import OptunaSweeper
from src import metrics
from src.config import agent_spec, shared_spec, validate
from src.population import AgentResult, Progress, run_forked, split_agents, train_population
from src.study import PruningPlan, TrialMonitor, curves_objective
from src.sweep import current_sweep
from src.tracking import (
    flatten,
    forked_client,
    log_result,
    open_experiment,
    open_run,
    retry,
    run_tags,
    tracking_uri,
)

log = logging.getLogger(__name__)
# Hydra finds plugins by scanning hydra_plugins/, which misses a setuptools editable install: register it here.
Plugins.instance().register(PopulationLauncher)
Plugins.instance().register(OptunaSweeper)


def summarize(cfg: DictConfig, result: AgentResult) -> dict[str, float]:
    """The run's paper metrics (eqs. 4-6 and Appendix A) and its mean return."""
    bounds = (cfg.env.r_min, cfg.env.r_max)
    returns = result.episode_return
    return {
        "convergence_stability": metrics.convergence_stability(returns, *bounds),
        "learnings": metrics.learnings(returns, *bounds),
        "mean_return": float(returns.mean()),
    }


def config_hash(resolved: dict) -> str:
    """Identity of a job: its resolved config without the tracking keys."""
    job = {k: v for k, v in resolved.items() if k != "mlflow"}
    return hashlib.sha1(json.dumps(job, sort_keys=True).encode()).hexdigest()[:16]


def task_overrides(cfg: DictConfig) -> str:
    """The job's Hydra overrides: from a launcher's sweep config, else from the running Hydra app."""
    if "hydra" in cfg:
        return " ".join(cfg.hydra.overrides.task)
    return " ".join(HydraConfig.get().overrides.task) if HydraConfig.initialized() else ""


def resolved_job(cfg: DictConfig) -> dict:
    """The resolved config, without the hydra node a launcher's sweep config carries."""
    return {
        key: OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
        for key, value in cfg.items()
        if key != "hydra"
    }


def train_jobs(
    cfgs: Sequence[DictConfig],
    workers: int = 1,
    population_size: int = 0,
    progress: Progress | None = None,
    finish: Callable[[int, dict[str, float]], Any] | None = None,
) -> list:
    """Validate every job, then train compatible jobs together, ``population_size`` agents at a time (0: all).

    Returns each job's summary, in order. A job whose config already has a FINISHED run in the
    current sweep is not trained again: its logged summary is used. With ``finish``, returns
    ``finish(job index, summary)`` instead, called in the worker process that trained the job
    right after its run is logged (in this process for a skipped job).
    """
    finish = finish or (lambda _i, summary: summary)
    for cfg in cfgs:
        validate(cfg)
    finished: dict[int, Any] = {}
    resolved = [resolved_job(cfg) for cfg in cfgs]
    hashes = [config_hash(r) for r in resolved]

    def group_key(i: int) -> tuple:
        cfg = cfgs[i]
        return tracking_uri(cfg.mlflow.tracking_uri), cfg.mlflow.experiment, repr(shared_spec(cfg))

    for (uri, experiment, _), group in groupby(sorted(range(len(cfgs)), key=group_key), key=group_key):
        client, experiment_id = open_experiment(uri, experiment)
        sweep = current_sweep(experiment_id)
        todo = list(group)
        if sweep is not None:
            logged = sweep.finished_jobs(client)
            skipped = [i for i in todo if hashes[i] in logged]
            finished |= {i: finish(i, logged[hashes[i]]) for i in skipped}
            todo = [i for i in todo if hashes[i] not in logged]
            if skipped:
                log.info("sweep %s: %d jobs already finished, %d to train", sweep.sweep_id, len(skipped), len(todo))
        step = population_size or len(todo) or 1
        for start in range(0, len(todo), step):
            batch = todo[start : start + step]
            jobs = [(cfgs[i], resolved[i], hashes[i]) for i in batch]

            def finish_in_batch(j: int, summary: dict[str, float], batch: list[int] = batch) -> Any:
                return finish(batch[j], summary)

            trained = _train_and_log(client, experiment_id, jobs, sweep, workers, progress, finish_in_batch)
            finished |= dict(zip(batch, trained, strict=True))
    return [finished[i] for i in range(len(cfgs))]


def _train_and_log(client, experiment_id, jobs, sweep, workers, progress, finish) -> list:
    """One population, split over worker processes. Each worker opens a RUNNING run per job, trains,
    and logs each job's curves, summary and artifacts as soon as its agent has finished; then
    ``finish(index in jobs, summary)``, whose results are returned in order."""
    uri = client.tracking_uri
    cfgs = [cfg for cfg, _, _ in jobs]
    shared, specs = shared_spec(cfgs[0]), [agent_spec(cfg) for cfg in cfgs]
    parent = os.getpid()

    trial_runs = [cfg.mlflow.get("parent_run_id") for cfg in cfgs]  # an Optuna trial's seeds share one

    def train_part(indices: list[int], send: Callable[[tuple[int, Any]], None]) -> None:
        part_client = client if os.getpid() == parent else forked_client(uri)
        plan = PruningPlan.current()
        bounds = (cfgs[0].env.r_min, cfgs[0].env.r_max)
        stop_early = None
        if plan is not None and any(trial_runs[i] in plan.trials for i in indices):
            stop_early = TrialMonitor(
                plan, [trial_runs[i] for i in indices], lambda c: curves_objective(c, *bounds, plan.weights)
            )
        runs: dict[int, RunInfo] = {}
        done: set[int] = set()  # jobs logged, finished and sent
        logging_time = 0.0

        def log_job(j: int, result: AgentResult) -> None:
            nonlocal logging_time
            start = time.perf_counter()
            i = indices[j]
            cfg, resolved, _ = jobs[i]
            pruned = bool(np.isnan(result.episode_return).any())  # stopped early: its trial was pruned
            summary = {"pruned": 1.0} if pruned else summarize(cfg, result)
            exploration = "temperature" if cfg.exploration.kind == "boltzmann" else "epsilon"
            yaml_text = OmegaConf.to_yaml(resolved)
            log_result(part_client, runs[i], result, exploration, summary, yaml_text, cfg.mlflow.log_curve_png)
            if pruned:
                retry(part_client.set_tag, runs[i].run_id, "pruned", "true")
            status = RunStatus.KILLED if pruned else RunStatus.FINISHED
            retry(part_client.set_terminated, runs[i].run_id, RunStatus.to_string(status))
            send((i, finish(i, summary)))
            done.add(i)
            logging_time += time.perf_counter() - start

        try:
            start = time.perf_counter()
            for i in indices:
                cfg, resolved, job_hash = jobs[i]
                tags = run_tags(cfg.seed, task_overrides(cfg)) | {"run_kind": "job", "config_hash": job_hash}
                if sweep is not None:
                    tags |= sweep.child_tags()
                if cfg.mlflow.get("parent_run_id"):
                    tags["mlflow.parentRunId"] = cfg.mlflow.parent_run_id
                runs[i] = open_run(part_client, experiment_id, flatten(resolved), tags)
            opened = time.perf_counter()
            train_population(shared, [specs[i] for i in indices], progress, log_job, stop_early)
            log.info(
                "worker %d: %d jobs in %.1fs: opening runs %.1fs, training %.1fs, logging and finishing jobs %.1fs",
                os.getpid(),
                len(indices),
                time.perf_counter() - start,
                opened - start,
                time.perf_counter() - opened - logging_time,
                logging_time,
            )
        except BaseException as error:
            status = RunStatus.KILLED if isinstance(error, KeyboardInterrupt) else RunStatus.FAILED
            for i, run in runs.items():
                if i not in done:
                    retry(part_client.set_terminated, run.run_id, RunStatus.to_string(status))
            raise

    finished: dict[int, Any] = {}
    try:
        run_forked(
            train_part, split_agents(specs, workers, groups=trial_runs), on_item=lambda item: finished.update([item])
        )
    except BaseException as error:
        # A run an interrupt hit between its creation and its bookkeeping is still RUNNING: end it.
        status = RunStatus.KILLED if isinstance(error, KeyboardInterrupt) else RunStatus.FAILED
        hashes = {job_hash for _, _, job_hash in jobs}
        running = retry(client.search_runs, [experiment_id], "attributes.status = 'RUNNING' and tags.run_kind = 'job'")
        for run in running:
            if run.data.tags.get("config_hash") in hashes:
                retry(client.set_terminated, run.info.run_id, RunStatus.to_string(status))
        raise
    return [finished[i] for i in range(len(jobs))]


def train(cfg: DictConfig) -> dict[str, float]:
    """Validate, train one agent, log it as one MLflow run; return its summary metrics."""
    return train_jobs([cfg])[0]


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> dict[str, float]:
    summary = train(cfg)
    print(" ".join(f"{k}={v:.4f}" for k, v in summary.items()))
    return summary


if __name__ == "__main__":
    main()
