"""The MLflow schema of this project: run kinds, tag names, the filter strings that select runs, and names and
params made from configs."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping
from enum import StrEnum
from typing import Any


class RunKind(StrEnum):
    """What an MLflow run stands for (tag ``run_kind``)."""

    SWEEP = "sweep"  # one multirun; its setups (or an Optuna study's trials) are its children
    JOB = "job"  # one trained agent, a child of its setup (or of its trial)
    SETUP = "setup"  # the seeds of one config of a sweep, aggregated; its seeds' jobs are its children
    TRIAL = "trial"  # one Optuna trial; its seeds' job runs are its children
    CONFIRMATION = "confirmation"  # a top trial of a study rerun on fresh seeds; those seeds' job runs are its children
    EVALUATION = "evaluation"  # greedy episodes of a job's saved agent (python -m src.evaluate), a child of the job
    IMPORTED = "imported"  # a run another tool trained, imported from its files (src.sources.imports)
    REPORT = "report"  # a report of runs another tool trained (python -m src.report source.kind=...); its setups
    # are its children, and the runs it imported theirs


class Tag(StrEnum):
    KIND = "run_kind"
    SWEEP_ID = "sweep_id"
    SWEEP_DIR = "sweep_dir"
    CONFIG_HASH = "config_hash"
    SETUP = "setup"
    SEED = "seed"
    OVERRIDES = "overrides"
    PRUNED = "pruned"
    ENGINE_BUILD = "engine_build"  # build mode, compiler and CPU of the kernels that trained the job
    DIVERGED = "diverged"  # a non-finite loss or Q-value (metric diverged_at_episode: where)
    TRIAL_NUMBER = "trial_number"
    STUDY_NAME = "study_name"
    STUDY_STORAGE = "study_storage"  # redacted of any password
    CONFIRM_ID = "confirm_id"  # a confirmation's identity: study, trial, its config and the fresh seeds (a hash)
    CONFIRM_SEEDS = "confirm_seeds"  # the fresh seeds of a confirmation, first-last
    COMPARISON = "comparison"  # confirm.seeds=auto: the winner against the runner-up, its outcome
    DRIVER = "driver"  # host/pid/start of the process that runs a sweep (its rerun ends what a dead one left)
    LEASE = "lease_until"  # until when (epoch s) a sweep run's driver holds it; it renews this while it lives
    END_REASON = "end_reason"  # why another process ended this run (its own died: Tracker.end_abandoned)
    CREATE_KEY = "create_key"  # on a tracking server, the key of the call that made the run: retried, it finds it
    PARENT = "mlflow.parentRunId"
    RUN_NAME = "mlflow.runName"
    GIT_COMMIT = "mlflow.source.git.commit"
    SOURCE = "source"  # an imported run's source: monitor, tensorboard, table
    SOURCE_PATH = "source_path"  # the files it came from (a table's runs: path#run); importing them again adds nothing


# Run names: the paper's grid axes always, then any other setting that varies, then the seed.
NAMED_ALWAYS = ("replay.capacity", "agent.batch_size")
SHORT_NAMES = {"replay.capacity": "cap", "agent.batch_size": "b", "seed": "s"}


def run_name(settings: Mapping[str, object]) -> str:
    """A run named after its settings, in order: ``cap500-b10-s3``; other keys by their last part, ``lr=0.01``."""
    return "-".join(
        f"{SHORT_NAMES[key]}{value}" if key in SHORT_NAMES else f"{key.rsplit('.', 1)[-1]}={value}"
        for key, value in settings.items()
    )


NOT_SETUP = ("seed", "mlflow.")  # params that do not define a setup


def setup_params(params: Mapping[str, str]) -> dict[str, str]:
    """The params that define a run's setup: all but the seed and the tracking keys."""
    return {k: v for k, v in params.items() if not k.startswith(NOT_SETUP)}


def setup_key(settings: Mapping[str, str]) -> str:
    """A setup's key: a hash of the settings that define it."""
    return hashlib.sha1(repr(sorted(settings.items())).encode()).hexdigest()[:12]


def setup_of(params: Mapping[str, str]) -> str:
    """A setup's key (tag ``setup``): ``setup_key`` of the params that define it (``setup_params``)."""
    return setup_key(setup_params(params))


# MLflow's UI treats an experiment without a kind as GenAI and opens it on traces.
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}


def runs_filter(kind: RunKind, sweep_id: str | None = None, status: str | None = None, **tags: str) -> str:
    """An MLflow search filter: runs of ``kind``, optionally of one sweep, one status and with these tag values."""
    clauses = [f"tags.{Tag.KIND} = '{kind}'"]
    if sweep_id is not None:
        clauses.append(f"tags.{Tag.SWEEP_ID} = '{sweep_id}'")
    clauses += [f"tags.{Tag(name)} = '{value}'" for name, value in tags.items()]
    if status is not None:
        clauses.append(f"attributes.status = '{status}'")
    return " and ".join(clauses)


def slug(text: str) -> str:
    """``agent.lr`` -> ``agent_lr``: a name for files and MLflow keys."""
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested config -> {"a.b": "value"}, as MLflow params; booleans and None as in YAML (true, null)."""
    flat: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)
    return flat
