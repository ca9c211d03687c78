"""What the documents share: running a sweep, reading it back, the provenance lines, and the verdicts of Double
DQN against DQN that two documents report."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import optuna
import pandas as pd
from optuna.trial import TrialState

from src.analysis.jobs import job_table
from src.analysis.panel import Panel
from src.analysis.replication import Reliability, reliability
from src.analysis.tables import analyze
from src.analysis.verdicts import VerdictFunction, level_comparison
from src.engine.kernels import cpu_model
from src.tracking.connection import search_all
from src.tracking.provenance import PROJECT_ROOT, git_commit
from src.tracking.run_schema import RunKind, runs_filter

DOCS = PROJECT_ROOT / "docs"
SWEEPS = {  # the 100-seed grids of docs/seeds.md and docs/seeds_auto.md: name -> overrides of experiment=paper_grid
    "DDQN 50": [],
    "DDQN 300": ["train.episodes=300"],
    "DQN 300": ["agent.double=false", "train.episodes=300"],
}
# The paper's reported values (section 5.2): figure -> {setting: value}.
DQN_LABELS = {"convergence_stability": "s_conv", "stable_gain": "stable gain", "mean_return": "mean return",
              "final_return": "final return", "experiment_stability": "s_exp"}  # fmt: skip


def run_train(uri: str, arguments: list[str]) -> float:
    """``python -m src.train`` with ``arguments`` against the store ``uri``; its wall time."""
    command = [sys.executable, "-m", "src.train", *arguments]
    start = time.perf_counter()
    out = subprocess.run(command, cwd=PROJECT_ROOT, env={**os.environ, "MLFLOW_TRACKING_URI": uri},
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(out.stdout[-3000:])
    return time.perf_counter() - start


def write_document(path: Path, lines: list[str], seconds: float) -> Path:
    """Write a generated document (its folder too) and say so with the time it took; its path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    print(f"wrote {path} in {seconds:.0f} s")
    return path


def provenance() -> list[str]:
    """A generated document's commit and machine lines."""
    return [
        f"- Commit: `{git_commit()}`",
        f"- Machine: {os.cpu_count()} cores ({cpu_model()}), {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}",
    ]


def sweep_tables(
    client, experiment_id: str, overrides: list[str], experiment: str, r_min: float = 0, r_max: float = 200
) -> tuple[pd.DataFrame, pd.DataFrame, float]:
    """The setups and jobs of the paper-grid sweep with ``overrides`` in ``experiment``, and the span from its
    first job's start to its last job's end (s)."""
    task = " ".join(["experiment=paper_grid", f"mlflow.experiment={experiment}", *overrides])
    sweeps = [
        r for r in search_all(client, experiment_id, runs_filter(RunKind.SWEEP)) if r.data.tags["overrides"] == task
    ]
    if not sweeps:
        raise SystemExit(f"no sweep for {task!r}")
    sweep_id = sweeps[0].data.tags["sweep_id"]
    jobs = job_table(client, experiment_id, sweep_id)
    runs = search_all(client, experiment_id, runs_filter(RunKind.JOB, sweep_id))
    span = (max(r.info.end_time for r in runs) - min(r.info.start_time for r in runs)) / 1000
    table = analyze(jobs, r_min, r_max)
    table = table.assign(capacity=table["replay.capacity"].astype(int), batch=table["agent.batch_size"].astype(int))
    return table, jobs, span


def command_line(module: str, **lists: list[str]) -> str:
    """The command that generated a document, as a user types it: each non-empty list of overrides as Hydra's
    ``name=[...]``, quoted for a shell."""
    listed = {name: ",".join(f"'{override}'" for override in overrides) for name, overrides in lists.items()}
    return " ".join([f"python -m {module}", *(f'"{name}=[{text}]"' for name, text in listed.items() if text)])


def completed_trials(storage: str, study: str) -> int:
    """How many trials of ``study`` in ``storage`` are complete (0 if there is no such study yet)."""
    try:
        return len(optuna.load_study(study_name=study, storage=storage).get_trials(states=[TrialState.COMPLETE]))
    except KeyError:
        return 0


def dqn_reliability(ddqn: pd.DataFrame, dqn: pd.DataFrame, r_min: float, r_max: float) -> dict[str, Reliability]:
    """Double DQN against DQN as verdicts (paired by seed over the capacities and minibatch sizes) with their
    replication probabilities: metric -> Reliability."""
    panel = Panel.from_jobs(pd.concat([ddqn, dqn], ignore_index=True), r_min, r_max)
    return {r.verdict.key.rsplit(", ", 1)[1]: r for r in reliability(panel, dqn_verdicts(panel))}


def dqn_verdicts(panel: Panel) -> VerdictFunction:
    """The verdict function of Double DQN against DQN on a panel of both (``agent.double`` true and false)."""
    double, single = sorted(panel.setups["agent.double"].unique(), key=lambda v: v.lower() != "true")
    return partial(
        level_comparison,
        factor="agent.double",
        a=double,
        b=single,
        metrics=tuple(DQN_LABELS),
        label="Double DQN vs DQN",
    )
