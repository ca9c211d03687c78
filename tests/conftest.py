"""Shared fixtures: configs composed with Hydra's compose API, a temporary MLflow store, a PostgreSQL server."""

import glob
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import urllib.request
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import gymnasium as gym
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from hydra import compose, initialize_config_dir
from hypothesis import settings
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

import src.config  # noqa: F401 (registers the structured-config schema the configs' defaults lists name)

# No time limit per example: a busy CI machine must not fail a property test on its clock.
settings.register_profile("no_deadline", deadline=None)
settings.load_profile("no_deadline")

CONF = Path(__file__).resolve().parents[1] / "conf"
TINY = ["train.episodes=3", "replay.capacity=50"]
POSTGRES_PASSWORD = "s3cret-pw"


class RangedCartPole(CartPoleEnv):
    """CartPole that states its per-step reward range, as some third-party envs still do."""

    reward_range = (-1.0, 2.0)


# envs without a preset in conf/env: one defines its reward range, one does not
gym.register(id="TestRanged-v0", entry_point=RangedCartPole, max_episode_steps=20)
gym.register(id="TestBoundless-v0", entry_point=CartPoleEnv, max_episode_steps=20)


@pytest.fixture
def tracking_uri(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A fresh sqlite store; MLFLOW_TRACKING_URI points at it so nothing reaches the user's mlruns/."""
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


@pytest.fixture
def make_cfg(tracking_uri: str) -> Callable[..., DictConfig]:
    def make(*overrides: str) -> DictConfig:
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            return compose(config_name="train", overrides=list(overrides))

    return make


@pytest.fixture
def client(tracking_uri: str) -> MlflowClient:
    return MlflowClient(tracking_uri)


def _as_postgres(*command: str) -> list[str]:
    """PostgreSQL refuses to run as root: its tools then run as the postgres user."""
    return ["runuser", "-u", "postgres", "--", *command] if os.geteuid() == 0 else list(command)


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[tuple[Path, str]]:
    """A real PostgreSQL server on 127.0.0.1 (Debian's ``postgresql``; ``.ci/run`` installs it): its bin folder
    and base URL. The URL holds a password that trust authentication ignores, so tests can check it is never
    recorded."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    assert found, "PostgreSQL is not installed: apt-get install -y postgresql (.ci/run does)"
    bin_dir = Path(found[-1]).parent
    data = Path(tempfile.mkdtemp(prefix="ddqn-postgres-"))  # outside pytest's root-only folders
    if os.geteuid() == 0:
        shutil.chown(data, "postgres")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    quiet = {"check": True, "stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    subprocess.run(_as_postgres(str(bin_dir / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres"), **quiet)
    # The server gets its own log file: a server holding the caller's pipes would keep ``run`` waiting forever.
    options = f"-p {port} -k {data} -c listen_addresses=127.0.0.1"
    start = [str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(data / "server.log"), "-o", options, "-w"]
    subprocess.run(_as_postgres(*start, "start"), **quiet)
    try:
        yield bin_dir, f"postgresql://postgres:{POSTGRES_PASSWORD}@127.0.0.1:{port}"
    finally:
        subprocess.run(_as_postgres(str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "fast", "stop"), **quiet)
        shutil.rmtree(data, ignore_errors=True)


@pytest.fixture
def postgres_url(postgres_server: tuple[Path, str]) -> Callable[[str], str]:
    """Makes a fresh database on the test server and returns its URL."""
    bin_dir, base = postgres_server
    port = base.rsplit(":", 1)[1]

    def database(name: str) -> str:
        unique = f"{name}_{uuid.uuid4().hex[:8]}"
        command = [str(bin_dir / "createdb"), "-h", "127.0.0.1", "-p", port, "-U", "postgres", unique]
        subprocess.run(_as_postgres(*command), check=True, capture_output=True)
        return f"{base}/{unique}"

    return database


def until(
    reached: Callable[[], bool], what: str, process: subprocess.Popen | None = None, seconds: float = 300
) -> bool:
    """Wait on a state, not on time: True once ``reached()`` holds, False if ``process`` ends first. Between two
    checks it waits for ``process`` to end (an event), else for a quarter second; AssertionError after
    ``seconds`` (a bound for a hung test, never the condition itself)."""
    pause = threading.Event()  # never set: its wait is the pause between two checks
    for _ in range(int(seconds * 4)):
        if reached():
            return True
        if process is None:
            pause.wait(0.25)
            continue
        try:
            process.wait(timeout=0.25)
        except subprocess.TimeoutExpired:
            continue
        return reached()
    raise AssertionError(f"not reached in {seconds:.0f} s: {what}")


def answers(url: str) -> bool:
    """Whether a server answers ``url``."""
    try:
        urllib.request.urlopen(url, timeout=2)
        return True
    except OSError:
        return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def serving(command: list[str], health_url: str, cwd: Path) -> Iterator[None]:
    """A server started in a session of its own, once ``health_url`` answers; then it and every process it
    started (``mlflow server`` starts job consumers) are stopped."""
    server = subprocess.Popen(
        command, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        if not until(lambda: answers(health_url), f"{command[:3]} answers at {health_url}", server, seconds=120):
            raise RuntimeError(f"{command[:3]} exited with {server.returncode}")
        yield
    finally:
        for stop in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(server.pid, stop)
            except ProcessLookupError:  # all gone already
                break
            if stop == signal.SIGTERM:
                try:
                    server.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    pass
