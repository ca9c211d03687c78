"""A sweep's MLflow runs, shaped: each job's run (named after its settings, tagged with its seed, identity and
parent) and each setup's run (all settings but the seed), in the order of the grid."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from src.config.check import lookup
from src.engine.loop import engine_identity
from src.execution.plan import Job
from src.tracking.provenance import base_tags
from src.tracking.run_schema import NAMED_ALWAYS, RunKind, Tag, run_name, setup_params
from src.tracking.sqlstore import NewRun
from src.tracking.sweep_runs import Sweep


def job_runs(jobs: Sequence[Job], sweep: Sweep | None, setups: Mapping[str, str] | None = None) -> list[NewRun]:
    """The jobs' MLflow runs: named after their settings, tagged with their seed, identity and parents: a job's
    trial run, else its setup's run in ``setups`` (setup key -> run id), else the sweep run."""
    names = job_names(jobs)
    runs = []
    for job, name in zip(jobs, names, strict=True):
        tags = base_tags(
            RunKind.JOB,
            seed=str(job.agent.seed),
            overrides=" ".join(job.overrides),
            config_hash=job.config_hash,
            engine_build=engine_identity(job.shared.engine, job.shared.device),
        )
        if sweep is not None:
            tags |= sweep.child_tags()
        parent = job.trial_run or (setups or {}).get(job.setup)
        if parent:
            tags[Tag.PARENT] = parent
        runs.append(NewRun(name=name[:250], tags=tags, params=job.params))
    return runs


def setup_runs(jobs: Sequence[Job], sweep: Sweep) -> dict[str, NewRun]:
    """{setup key: run} of the jobs' setups (all params but the seed), children of the sweep run, in the order of
    the grid: named as their jobs without the seed (``cap500-b10``), with the params that define them. An Optuna
    trial's jobs have none: their trial run stands for their setup."""
    first: dict[str, Job] = {}  # each setup's first job
    for job in jobs:
        if job.trial_run is None:
            first.setdefault(job.setup, job)
    names = job_names(list(first.values()), with_seed=False)
    return {
        key: NewRun(name[:250], sweep.setup_tags(key), setup_params(job.params))
        for (key, job), name in zip(first.items(), names, strict=True)
    }


def seed_order(jobs: Sequence[Job]) -> list[Job]:
    """The jobs by setup, in the order of the grid, and by seed: the order of their rows in MLflow's runs table."""
    first: dict[str, int] = {}
    rank = [first.setdefault(job.setup, len(first)) for job in jobs]
    return [jobs[i] for i in sorted(range(len(jobs)), key=lambda i: (rank[i], jobs[i].resolved["seed"]))]


def job_names(jobs: Sequence[Job], with_seed: bool = True) -> list[str]:
    """``cap500-b10-s3``: the grid axes, each other overridden setting that differs between the jobs, the seed
    (unless not ``with_seed``: a setup's name)."""
    settings = []
    for job in jobs:
        pairs = (o.lstrip("+~").partition("=") for o in job.overrides)
        settings.append({k: v for k, _, v in pairs if k != "seed" and not k.startswith(("mlflow.", "hydra"))})
    keys = dict.fromkeys(k for own in settings for k in own if k not in NAMED_ALWAYS)
    varying = [k for k in keys if len({own.get(k) for own in settings}) > 1]
    return [
        run_name(
            {key: lookup(job.resolved, key) for key in NAMED_ALWAYS}
            | {key: own[key] for key in varying if key in own}
            | ({"seed": job.agent.seed} if with_seed else {})
        )
        for job, own in zip(jobs, settings, strict=True)
    ]
