"""Plan: setups (jobs that differ only in their seed, one composed config each) -> validated, hashed jobs,
grouped into populations. Each setup's config is checked and resolved once; a job is its setup's spec with its own
seed. Pure; no run exists yet."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, open_dict, read_write

from src.config import ConfigError, validate
from src.config.check import check_seed
from src.config.containers import plain
from src.config.schema import settle_for_env
from src.engine.envs import env_backend_identity, resolve_env_backend, return_bounds
from src.engine.loop import check_network, engine_identity, resolve_engine
from src.engine.spec import ENGINES, ENV_BACKENDS, MLP, AgentSpec, SharedSpec
from src.execution.batch import SetupJobs
from src.execution.split import balanced_split, population_cost
from src.tracking.connection import store_uri
from src.tracking.run_schema import flatten, setup_of

log = logging.getLogger(__name__)


def resolved_job(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config, without the hydra node a launcher's sweep config carries."""
    return plain(cfg, resolve=True, without=("hydra",))


def job_params(resolved: dict[str, Any]) -> dict[str, str]:
    """The job's settings as MLflow params: its resolved config without the tracking keys (``mlflow.*``)."""
    return flatten({key: value for key, value in resolved.items() if key != "mlflow"})


def config_hash(resolved: dict[str, Any]) -> str:
    """Identity of a job: its resolved config without the tracking keys (with the engine and env backend that
    run it), that engine's build (its numbers are bit-identical per build: a sweep resumed on another CPU,
    compiler or torch trains its jobs again) and the env backend's version."""
    job = {k: v for k, v in resolved.items() if k != "mlflow"}
    identity = engine_identity(job["engine"]["name"], job["engine"]["device"])
    identity += " | " + env_backend_identity(job["env"]["backend"])
    return hashlib.sha1((json.dumps(job, sort_keys=True) + identity).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Job:
    """One job: a row (setup, seed); index = its position in Hydra's job order."""

    index: int
    store: tuple[str, str]  # (tracking URI, experiment) of its run
    cfg: DictConfig  # its setup's config: read only keys other than the seed
    overrides: list[str]  # its own Hydra overrides
    resolved: dict[str, Any]
    params: dict[str, str]  # its settings as MLflow params (``job_params``)
    setup: str  # its setup's key (``setup_of``)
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


def use_engine(cfg: DictConfig, chosen: dict[tuple, tuple[str, str]]) -> None:
    """Set ``engine.name`` and ``engine.device`` to the engine that will train the job, so its params and
    identity say which ran. ``auto`` picks native where the kernels build and the network is the MLP they
    implement, else torch; one log line per choice (``chosen`` caches them). An unknown name is left for the
    config check to report."""
    name, device, why = cfg.engine.name, cfg.engine.device, ""
    if name not in ("auto", *ENGINES):
        return
    if name == "auto" and cfg.agent.network.get("_target_") != MLP:
        name, why = "torch", f"the C kernels implement {MLP} only"
    if (name, device) not in chosen:
        engine, resolved, fallback = resolve_engine(name, device)
        why = why or fallback
        on = f" on {resolved}" if engine == "torch" else " (the C kernels)"
        log.info("engine: %s%s%s", engine, on, f" (auto: {why})" if why else "")
        chosen[name, device] = engine, resolved
    with read_write(cfg.engine), open_dict(cfg.engine):  # flags set on a small node: cheap to clear again
        cfg.engine.name, cfg.engine.device = chosen[name, device]


def use_env_backend(cfg: DictConfig, chosen: dict[tuple, str]) -> None:
    """Set ``env.backend`` to the backend that will step the job's envs, so its params and identity say which ran
    (``auto``: ``resolve_env_backend``); one log line per choice (``chosen`` caches them). An unknown backend or
    env is left for the config check to report."""
    backend, env_id = cfg.env.backend, cfg.env.id
    if backend not in ("auto", *ENV_BACKENDS) or not isinstance(env_id, str):
        return
    if (backend, env_id) not in chosen:
        try:
            resolved, why = resolve_env_backend(backend, env_id)
        except ValueError:  # an unusable env: the config check says why
            return
        log.info("env backend for %s: %s%s", env_id, resolved, f" (auto: {why})" if why else "")
        chosen[backend, env_id] = resolved
    with read_write(cfg.env), open_dict(cfg.env):
        cfg.env.backend = chosen[backend, env_id]


def use_env_bounds(cfg: DictConfig) -> None:
    """Null return bounds (an env without a preset, or ``env.id`` changed alone) become the env's own, where it
    defines its reward range; else they stay null for the config check to report."""
    if cfg.env.r_min is not None and cfg.env.r_max is not None or not isinstance(cfg.env.id, str):
        return
    try:
        bounds = return_bounds(cfg.env.id, cfg.env.max_episode_steps)
    except ValueError:  # an unusable env: the config check says why
        return
    if bounds is not None:
        with read_write(cfg.env), open_dict(cfg.env):
            cfg.env.r_min, cfg.env.r_max = bounds


def plan_jobs(setups: Sequence[SetupJobs]) -> list[Job]:
    """Check every setup's config once, that its engine runs here (a C compiler for native, a device for torch)
    and what the engine will make of it, and every job's seed (all problems of all jobs in one ConfigError);
    then hash each job, in Hydra's job order. So nothing is tracked for a job that cannot train."""
    problems = []
    chosen: dict[tuple, tuple[str, str]] = {}
    backends: dict[tuple, str] = {}
    jobs = []
    alone = sum(len(setup.indices) for setup in setups) == 1
    for setup in setups:
        cfg = setup.config
        try:
            use_engine(cfg, chosen)
            settle_for_env(cfg.env)
            use_env_backend(cfg, backends)
            use_env_bounds(cfg)
            resolved = resolved_job(cfg)
            # the schema's rules and the engine's own limits, before any run exists
            shared, agent = validate(resolved)
            check_network(shared)
        except (ConfigError, ValueError, RuntimeError) as error:
            problems.append(str(error) if alone else f"job {setup.indices[0]}: {error}")
            continue
        trial = cfg.mlflow.get("parent_run_id")
        store = (store_uri(cfg.mlflow), cfg.mlflow.experiment)
        params = job_params(resolved)
        key = setup_of(params)
        for index, seed, overrides in zip(setup.indices, setup.seeds, setup.overrides, strict=True):
            try:
                check_seed(seed)
            except ConfigError as error:
                problems.append(str(error) if alone else f"job {index}: {error}")
                continue
            own = resolved | {"seed": seed}
            own_agent = dataclasses.replace(agent, seed=seed)
            own_params = params | job_params({"seed": seed})
            jobs.append(
                Job(
                    index, store, cfg, list(overrides), own, own_params, key, config_hash(own), shared, own_agent, trial
                )
            )
    if problems:
        raise ConfigError("\n".join(problems))
    return sorted(jobs, key=lambda job: job.index)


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
