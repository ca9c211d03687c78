"""The job table: one row per job (one setup and seed) of a sweep, as the report's computations take it.

Columns ``run_id``, ``seed``, ``setup`` (``run_schema.setup_of``), ``params`` (the setup's), ``returns`` (the episode
returns clipped to the env's bounds) and ``diverged``; rows by setup, its params compared as numbers where they are
numbers, then by seed.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from mlflow.tracking import MlflowClient

from src.analysis import metrics
from src.tracking.run_schema import setup_of, setup_params
from src.tracking.sweep_runs import finished_job_curves

CURVE = "episode_return"


def job_row(run_id: str, params: dict[str, str], returns: np.ndarray, summary: dict[str, float]) -> dict:
    return {
        "run_id": run_id,
        "seed": int(params["seed"]),
        "setup": setup_of(params),
        "params": setup_params(params),
        "returns": metrics.clip_to_bounds(returns, float(params["env.r_min"]), float(params["env.r_max"]))[0],
        "diverged": summary.get("diverged_at_episode", 0) > 0,
    }


def _number_or_text(value: str) -> tuple[int, float | str]:
    try:
        return 0, float(value)
    except ValueError:
        return 1, value


def job_frame(rows: list[dict]) -> pd.DataFrame:
    """The job table of ``rows`` in one order, whatever order its runs arrived in (workers finish in any order)."""

    def order(row: dict) -> tuple:
        return tuple((k, _number_or_text(v)) for k, v in sorted(row["params"].items())), row["setup"], row["seed"]

    return pd.DataFrame(sorted(rows, key=order))


def outcome_table(outcomes: list) -> pd.DataFrame:
    """One row per job outcome (``src.train.JobOutcome``) of a sweep, as ``job_table`` reads them from MLflow."""
    return job_frame([job_row(o.run_id, o.params, o.episode_return, o.summary) for o in outcomes])


def job_table(client: MlflowClient, experiment_id: str, sweep_id: str) -> pd.DataFrame:
    """One row per FINISHED job run of the sweep, read from MLflow."""
    runs = finished_job_curves(client, experiment_id, sweep_id, CURVE)
    if not runs:
        raise ValueError(f"sweep {sweep_id} has no finished job runs in experiment {experiment_id}")
    return job_frame([job_row(*run) for run in runs])
