"""Progress: plain log lines when output is not a terminal, a live bar on one (a real pseudo-terminal)."""

import fcntl
import logging
import os
import pty
import struct
import sys
import termios
from pathlib import Path

import pytest

from src.execution.progress import Progress

ROOT = Path(__file__).resolve().parents[1]


def test_not_a_terminal_logs_lines_at_most_every_interval_and_at_the_end(caplog):
    log = logging.getLogger("progress-test")
    with caplog.at_level(logging.INFO, logger="progress-test"), Progress(3, "jobs", log, every=3600) as progress:
        progress.update(counts={"agents training": 3})
        progress.update(1, {"agents training": 2})
        progress.update(2, {"agents training": 0})
    assert [r.getMessage().split(", 0s")[0] for r in caplog.records] == ["jobs finished 3/3, agents training 0"]


def in_terminal(command: list[str], env: dict[str, str]) -> str:
    """Run ``command`` on a 120-column pseudo-terminal; everything it printed."""
    pid, fd = pty.fork()
    if pid == 0:  # the child: its stdin, stdout and stderr are the terminal
        os.chdir(ROOT)
        os.execvpe(command[0], command, env)
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    out = b""
    while True:
        try:
            data = os.read(fd, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        out += data
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, out.decode(errors="replace")[-3000:]
    return out.decode(errors="replace")


@pytest.mark.slow
def test_a_study_on_a_terminal_shows_bars_for_its_trials_and_jobs(tmp_path):
    command = [
        sys.executable, "-m", "src.train", "-m", "hparams_search=stability", "hydra.sweeper.n_trials=4",
        "hydra.sweeper.confirm.enabled=false",
        "hydra.sweeper.trials_per_batch=2", "hydra.sweeper.seeds_per_trial=2", "train.episodes=30",
        f"hydra.sweeper.storage=sqlite:///{tmp_path / 'optuna.db'}", f"hydra.sweep.dir={tmp_path / 'study'}",
    ]  # fmt: skip
    out = in_terminal(command, {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'mlflow.db'}"})
    frames = out.replace("\r", "\n")
    assert "| 2/4 [" in frames and "trials" in frames and "complete=2" in frames  # the study's bar (trials/s)
    assert "jobs" in frames and "agents training=" in frames  # each batch's jobs
    assert "trials finished" not in frames and "best params of study" in frames  # log lines print above
