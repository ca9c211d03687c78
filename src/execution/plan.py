"""Plan: composed job configs -> validated, hashed jobs, grouped into populations. Pure; no run exists yet."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf

from src.config import ConfigError, agent_spec, shared_spec, validate
from src.execution.split import balanced_split, population_cost
from src.native import build_identity, library
from src.population import AgentSpec, SharedSpec, check_specs
from src.tracking.runs import tracking_uri


def resolved_job(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config, without the hydra node a launcher's sweep config carries."""
    return {
        key: OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
        for key, value in cfg.items()
        if key != "hydra"
    }


def config_hash(resolved: dict[str, Any]) -> str:
    """Identity of a job: its resolved config without the tracking keys, and the kernels' build (their numbers
    are bit-identical per build: a sweep resumed on another CPU or compiler trains its jobs again)."""
    job = {k: v for k, v in resolved.items() if k != "mlflow"}
    return hashlib.sha1((json.dumps(job, sort_keys=True) + build_identity()).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Job:
    """One job: index = its position in the planned list (Hydra's job order)."""

    index: int
    store: tuple[str, str]  # (tracking URI, experiment) of its run
    cfg: DictConfig
    resolved: dict[str, Any]
    config_hash: str
    shared: SharedSpec
    agent: AgentSpec
    trial_run: str | None  # the Optuna trial run whose seed this job is (mlflow.parent_run_id)


@dataclass(frozen=True)
class Population:
    """Jobs that can train together: one tracking store and experiment, one shared spec."""

    uri: str
    experiment: str
    shared: SharedSpec
    jobs: list[Job]


def plan_jobs(cfgs: Sequence[DictConfig]) -> list[Job]:
    """Check every config and what the engine will make of it (all problems of all jobs in one ConfigError), and
    that the kernels build here; then resolve and hash each. So nothing is tracked for a job that cannot train."""
    problems = []
    for index, cfg in enumerate(cfgs):
        try:
            validate(cfg)
            check_specs(shared_spec(cfg), [agent_spec(cfg)])  # the engine's own limits, before any run exists
        except (ConfigError, ValueError) as error:
            problems.append(f"job {index}: {error}" if len(cfgs) > 1 else str(error))
    if problems:
        raise ConfigError("\n".join(problems))
    library()  # a missing or failing C compiler stops here, with its message
    jobs = []
    for index, cfg in enumerate(cfgs):
        resolved = resolved_job(cfg)
        trial = cfg.mlflow.get("parent_run_id")
        store = (tracking_uri(cfg.mlflow.tracking_uri), cfg.mlflow.experiment)
        jobs.append(Job(index, store, cfg, resolved, config_hash(resolved), shared_spec(cfg), agent_spec(cfg), trial))
    return jobs


def populations(jobs: Sequence[Job], population_size: int = 0) -> list[Population]:
    """Group jobs by store, experiment and shared spec, in order of first appearance; at most
    ``population_size`` agents each (0: no limit). An Optuna trial's seeds stay in one population."""
    groups: dict[tuple, list[Job]] = {}
    for job in jobs:
        groups.setdefault((*job.store, job.shared), []).append(job)
    out = []
    for (uri, experiment, shared), members in groups.items():
        for chunk in chunks(members, population_size):
            out.append(Population(uri, experiment, shared, chunk))
    return out


def chunks(jobs: list[Job], size: int) -> list[list[Job]]:
    """Consecutive chunks of about ``size`` jobs (0: one chunk); a trial's seeds are never split."""
    if size <= 0:
        return [jobs]
    out: list[list[Job]] = [[]]
    for job in jobs:
        previous = out[-1][-1] if out[-1] else None
        same_trial = previous is not None and job.trial_run is not None and job.trial_run == previous.trial_run
        if len(out[-1]) >= size and not same_trial:
            out.append([])
        out[-1].append(job)
    return out


def parts(populations: Sequence[Population], workers: int) -> list[list[Job]]:
    """Every population's jobs in ``workers`` parts of about equal cost, costliest part first (a pool of
    workers then finishes them about together); a trial's seeds stay in one part."""
    out = []
    for population in populations:
        jobs = population.jobs
        split = balanced_split([j.agent for j in jobs], workers, groups=[j.trial_run for j in jobs])
        out += [[jobs[i] for i in indices] for indices in split]
    return sorted(out, key=lambda p: -population_cost(p[0].shared, [j.agent for j in p]))
