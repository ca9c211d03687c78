"""Where a run comes from: the project's checkout and git commit, and the tags every run of a kind carries."""

from __future__ import annotations

import os
import subprocess
import sys
from functools import cache
from pathlib import Path

from mlflow.tracking.context.databricks_cluster_context import DatabricksClusterRunContext
from mlflow.tracking.context.databricks_command_context import DatabricksCommandRunContext
from mlflow.tracking.context.databricks_job_context import DatabricksJobRunContext
from mlflow.tracking.context.databricks_notebook_context import DatabricksNotebookRunContext
from mlflow.tracking.context.databricks_repo_context import DatabricksRepoRunContext
from mlflow.tracking.context.jupyter_notebook_context import JupyterNotebookRunContext
from mlflow.tracking.context.registry import resolve_tags

from src.tracking.run_schema import RunKind, Tag

PROJECT_ROOT = Path(__file__).resolve().parents[2]


@cache
def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=PROJECT_ROOT, capture_output=True, text=True, timeout=10)
    except OSError:
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def base_tags(kind: RunKind, **tags: str | None) -> dict[str, str]:
    """The tags every run of ``kind`` carries, with the given ones (None values left out)."""
    named = {str(Tag(name)): value for name, value in tags.items() if value is not None}
    return {**system_tags(), Tag.KIND: str(kind), **named}


@cache
def system_tags() -> dict[str, str]:
    """MLflow's standard tags for runs started by this process (user, source name and type, as its fluent
    ``start_run`` sets them) and the project's git commit where it is a checkout."""
    commit = git_commit()
    return resolve_tags(ignore=contexts_not_here()) | ({Tag.GIT_COMMIT: commit} if commit != "unknown" else {})


def contexts_not_here() -> list[type]:
    """MLflow's notebook and Databricks run contexts, where this process is in neither (it has not loaded IPython
    and is not on a Databricks runtime): their checks import IPython, half a second of every command."""
    if "IPython" in sys.modules or "DATABRICKS_RUNTIME_VERSION" in os.environ:
        return []
    return [
        JupyterNotebookRunContext,
        DatabricksNotebookRunContext,
        DatabricksJobRunContext,
        DatabricksClusterRunContext,
        DatabricksCommandRunContext,
        DatabricksRepoRunContext,
    ]
