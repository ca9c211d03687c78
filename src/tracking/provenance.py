"""Where a run comes from: the project's checkout and git commit, and the tags every run of a kind carries."""

from __future__ import annotations

import subprocess
from functools import cache
from pathlib import Path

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
    return resolve_tags() | ({Tag.GIT_COMMIT: commit} if commit != "unknown" else {})
