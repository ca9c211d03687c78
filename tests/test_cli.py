"""Expected failures end a command with one message and exit status 1, no traceback; HYDRA_FULL_ERROR=1 shows it."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from src.cli import expected, message, run_command
from src.config.check import ConfigError
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[1]


def _command(tmp_path: Path, module: str, *overrides: str, **env: str) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if k not in ("HYDRA_FULL_ERROR", "MLFLOW_TRACKING_URI")}
    return subprocess.run(
        [sys.executable, "-m", module, *overrides, f"hydra.run.dir={tmp_path / 'out'}"],
        cwd=tmp_path,
        env={**base, "PYTHONPATH": str(ROOT), "DDQN_STABILITY_SERVER_PATIENCE": "1", **env},
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_an_unreachable_server_is_one_message_and_full_error_shows_the_traceback(tmp_path):
    url = f"mlflow.tracking_uri=http://127.0.0.1:{free_port()}"  # nothing listens there
    out = _command(tmp_path, "src.train", url, "train.episodes=2")
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr[-2000:]
    assert out.stderr.strip().splitlines()[-1].startswith("error: the tracking server stayed unreachable")
    full = _command(tmp_path, "src.train", url, "train.episodes=2", HYDRA_FULL_ERROR="1")
    assert full.returncode == 1 and "Traceback" in full.stderr and "TrackingUnreachable" in full.stderr


@pytest.mark.parametrize(
    ("module", "overrides", "says"),
    [
        ("src.train", ["agent.lr=abc"], "could not be converted to Float"),
        ("src.train", ["agent.lr=-1"], "agent.lr"),
        ("src.report", ["source.kind=monitor", "source.path=no-such-folder"], "error: "),
    ],
)
def test_a_bad_config_or_source_is_one_message(tmp_path, module, overrides, says):
    out = _command(tmp_path, module, *overrides, f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}")
    assert out.returncode == 1 and "Traceback" not in out.stderr and says in out.stderr, out.stderr[-2000:]
    assert not (tmp_path / "mlflow.db").exists() or module == "src.report"  # a bad config tracks nothing


def test_which_failures_are_expected():
    assert expected(ConfigError("agent.lr: must be > 0")) and expected(OSError(errno.ENOSPC, "No space left"))
    assert not expected(OSError(errno.EACCES, "Permission denied")) and not expected(ValueError("a bug"))
    assert message(ValueError("plain")) == "plain"


def test_run_command_keeps_a_users_full_error_setting_and_unexpected_tracebacks(monkeypatch):
    def fails(error: Exception):
        def app() -> None:
            raise error

        return app

    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit, match="error: agent.lr: must be > 0"):
        run_command(fails(ConfigError("agent.lr: must be > 0")))
    assert "HYDRA_FULL_ERROR" not in os.environ
    with pytest.raises(ValueError, match="a bug"):
        run_command(fails(ValueError("a bug")))
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(ConfigError):
        run_command(fails(ConfigError("agent.lr: must be > 0")))
    assert os.environ["HYDRA_FULL_ERROR"] == "1"


def test_the_seeds_document_says_how_to_set_its_seeds(tmp_path):
    """``extra`` reaches every sweep; a seed override there would clash with the document's own ``seeds``."""
    out = _command(
        tmp_path, "src.seeds", "extra=['seed=range(3)']", f"mlflow.tracking_uri=sqlite:///{tmp_path / 'm.db'}"
    )
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr[-2000:]
    assert "use seeds=N" in out.stderr and not (tmp_path / "m.db").exists()
