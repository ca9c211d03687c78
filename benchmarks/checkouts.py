"""Run this project's command line from another commit, checked out in a temporary git worktree, so that a
benchmark measures a baseline and this checkout in the same run on the same machine."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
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


@dataclass(frozen=True)
class Run:
    wall: float  # seconds
    cpu: float  # user and system seconds of the command and the processes it waited for (its workers)
    peak_mb: float  # the command's own peak resident memory (its workers' not counted)
    driver_cpu: float  # user and system seconds of the command's own process (its workers' not counted)
    output: str  # stdout and stderr


# Runs a module as ``python -m`` does and writes the process's own peak resident memory (kB) and CPU seconds to a
# file at exit.
PEAK_WRAPPER = (
    "import atexit, resource, runpy, sys\n"
    "out, module = sys.argv[1], sys.argv[2]\n"
    "sys.argv = [module, *sys.argv[3:]]\n"
    "own = lambda: resource.getrusage(resource.RUSAGE_SELF)\n"
    "atexit.register(lambda: open(out, 'w').write(f'{own().ru_maxrss} {own().ru_utime + own().ru_stime}'))\n"
    "runpy.run_module(module, run_name='__main__', alter_sys=True)\n"
)


def measured_run(root: Path, arguments: list[str], store: Path) -> Run:
    """``python -m src.train ARGUMENTS`` from ``root`` with a fresh MLflow store: its wall and CPU time, its own
    peak memory and CPU time, and its output."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{store / 'mlflow.db'}"}
    peak = store / "peak_kb"
    command = [sys.executable, "-c", PEAK_WRAPPER, str(peak), "src.train", *arguments]
    command.append(f"hydra.sweep.dir={store / 'multirun'}")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    out = subprocess.run(command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise SystemExit(out.stdout[-3000:])
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    peak_kb, driver_cpu = peak.read_text().split()
    return Run(wall, cpu, int(peak_kb) / 1024, float(driver_cpu), out.stdout)
