"""Run this project's command line from another commit, checked out in a temporary git worktree, so that a
benchmark measures a baseline and this checkout in the same run on the same machine."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextmanager
def checkout(ref: str | None) -> Iterator[Path]:
    """The project root at ``ref`` (None: this checkout), removed afterwards."""
    if ref is None:
        yield ROOT
        return
    folder = Path(tempfile.mkdtemp(prefix="ddqn-baseline-"))
    subprocess.run(["git", "worktree", "add", "--detach", str(folder), ref], cwd=ROOT, check=True, capture_output=True)
    try:
        yield folder
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(folder)], cwd=ROOT, capture_output=True)


def run_train(root: Path, arguments: list[str], store: Path) -> tuple[float, str]:
    """``python -m src.train ARGUMENTS`` from ``root`` with a fresh MLflow store; its wall time and output."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{store / 'mlflow.db'}"}
    command = [sys.executable, "-m", "src.train", *arguments, f"hydra.sweep.dir={store / 'multirun'}"]
    start = time.perf_counter()
    out = subprocess.run(command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise SystemExit(out.stdout[-3000:])
    return wall, out.stdout
