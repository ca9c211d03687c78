"""Shared fixtures: configs composed with Hydra's compose API, a temporary MLflow store, a PostgreSQL server."""

import glob
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import urllib.parse
import urllib.request
import uuid
from collections.abc import Callable, Iterator
from contextlib import closing
from pathlib import Path
from typing import NamedTuple

import gymnasium as gym
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from hydra import compose, initialize_config_dir
from hypothesis import settings
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

import src.config  # noqa: F401 (registers the structured-config schema the configs' defaults lists name)

# One OpenMP thread in every test process and the processes the tests start (before torch is imported): CI runs
# three test processes on two cores, and two torch processes with a thread per core each spin-wait for each other
# (two concurrent rl-zoo3 runs took 5x their CPU time). The engine sets one thread itself (src/engine/torch_engine.py).
os.environ.setdefault("OMP_NUM_THREADS", "1")
# No time limit per example: a busy CI machine must not fail a property test on its clock.
settings.register_profile("no_deadline", deadline=None)
settings.load_profile("no_deadline")

CONF = Path(__file__).resolve().parents[1] / "conf"
TINY = ["train.episodes=3", "replay.capacity=50"]
POSTGRES_PASSWORD = "s3cret-pw"


PHASES = pytest.StashKey[dict]()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """Each phase's report kept on its test item, for fixtures that act on a failure (``failed``)."""
    report = yield
    item.stash.setdefault(PHASES, {})[report.when] = report
    return report


def failed(item: pytest.Item) -> bool:
    """Whether ``item``'s test body failed (for use in a fixture's teardown)."""
    call = item.stash.get(PHASES, {}).get("call")
    return call is not None and call.failed


class RangedCartPole(CartPoleEnv):
    """CartPole that states its per-step reward range, as some third-party envs still do."""

    reward_range = (-1.0, 2.0)


# envs without a preset in conf/env: one defines its reward range, one does not
gym.register(id="TestRanged-v0", entry_point=RangedCartPole, max_episode_steps=20)
gym.register(id="TestBoundless-v0", entry_point=CartPoleEnv, max_episode_steps=20)


@pytest.fixture(scope="session")
def store_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An empty MLflow sqlite store, its schema made once per test process: MLflow's migrations take 1-2 s a store."""
    path = tmp_path_factory.mktemp("store-template") / "mlflow.db"
    MlflowClient(f"sqlite:///{path}").search_experiments()
    return path


def fresh_store(template: Path, path: Path) -> str:
    """A copy of the empty store ``template`` at ``path``; its URI."""
    path.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(template, path)
    return f"sqlite:///{path}"


def nothing_tracked(uri: str) -> bool:
    """Whether the sqlite store holds no run and no experiment but MLflow's Default (or does not exist)."""
    path = Path(uri.removeprefix("sqlite:///"))
    if not path.exists():
        return True
    with closing(sqlite3.connect(path)) as db:
        counts = "SELECT (SELECT COUNT(*) FROM runs), (SELECT COUNT(*) FROM experiments)"
        runs, experiments = db.execute(counts).fetchone()
    return runs == 0 and experiments <= 1


@pytest.fixture
def tracking_uri(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, store_template: Path) -> str:
    """A fresh sqlite store; MLFLOW_TRACKING_URI points at it so nothing reaches the user's mlruns/."""
    uri = fresh_store(store_template, tmp_path / "mlruns" / "mlflow.db")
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


class PostgresServer(NamedTuple):
    bin_dir: Path
    url: str  # without a database
    restart: Callable[[], None]
    data: Path


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresServer]:
    """A real PostgreSQL server on 127.0.0.1 (Debian's ``postgresql``; ``.ci/run`` installs it): its bin folder,
    base URL and a restart. The URL holds a password that trust authentication ignores, so tests can check it is
    never recorded."""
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

    def restart() -> None:
        """A fast restart (its clients' connections cut), once the server accepts connections again."""
        subprocess.run(_as_postgres(*start, "-m", "fast", "restart"), **quiet)

    try:
        yield PostgresServer(bin_dir, f"postgresql://postgres:{POSTGRES_PASSWORD}@127.0.0.1:{port}", restart, data)
    finally:
        subprocess.run(_as_postgres(str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "fast", "stop"), **quiet)
        shutil.rmtree(data, ignore_errors=True)


@pytest.fixture
def postgres_url(postgres_server: PostgresServer) -> Callable[[str], str]:
    """Makes a fresh database on the test server and returns its URL."""
    bin_dir, base = postgres_server.bin_dir, postgres_server.url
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


class Server:
    """A server in a session of its own, that a test can stop (with every process it started: ``mlflow server``
    starts workers) and start again on the same port."""

    def __init__(self, command: list[str], health_url: str, cwd: Path, env: dict[str, str] | None = None) -> None:
        self.command, self.health_url, self.cwd, self.env = command, health_url, cwd, env
        parts = urllib.parse.urlsplit(health_url)
        self.url = f"{parts.scheme}://{parts.netloc}"  # where it serves
        self.process: subprocess.Popen | None = None

    def start(self) -> None:
        """Start it and return once ``health_url`` answers (bounded: about 4 minutes on a loaded machine)."""
        self.process = subprocess.Popen(
            self.command, cwd=self.cwd, env=self.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        what = f"{self.command[:3]} answers at {self.health_url}"
        try:
            if until(lambda: answers(self.health_url), what, self.process, seconds=240):
                return
        except AssertionError:
            self.stop()
            raise
        code = self.process.poll()
        self.stop()
        raise RuntimeError(f"{self.command[:3]} exited with {code}")

    def stop(self, first: signal.Signals = signal.SIGTERM) -> None:
        """``first`` to its process group, then SIGKILL to what is left; waits until the server has exited."""
        if self.process is None:
            return
        for stop in (first, signal.SIGKILL):
            try:
                os.killpg(self.process.pid, stop)
            except ProcessLookupError:  # all gone already
                break
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                pass
        self.process.wait()
        self.process = None

    def __enter__(self) -> "Server":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


serving = Server  # ``with serving(command, health_url, cwd):`` a server for the block
# MLflow 3's servers start GenAI job runners (huey consumers, each a process that imports MLflow) unless told not to;
# these tests use none
NO_JOB_RUNNERS = {"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}


def mlflow_server(
    tmp_path: Path, *options: str, port: int = 0, env: dict[str, str] | None = None, backend: str | None = None
) -> Server:
    """``mlflow server`` on 127.0.0.1 with a database backend (default sqlite in ``tmp_path``) and its own artifact
    destination in ``tmp_path`` (not started); MLflow's GenAI job runners off, which these tests do not use."""
    port, backend = port or free_port(), backend or f"sqlite:///{tmp_path / 'server.db'}"
    command = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", backend,
               "--artifacts-destination", (tmp_path / "server-artifacts").as_uri(), "--host", "127.0.0.1",
               "--port", str(port), "--workers", "1", *options]  # fmt: skip
    env = {**(env or os.environ), **NO_JOB_RUNNERS}
    return Server(command, f"http://127.0.0.1:{port}/health", tmp_path, env)


def mlflow_ui(tmp_path: Path, tracking_uri: str, program: tuple[str, ...] = (sys.executable, "-m", "mlflow")) -> Server:
    """``mlflow ui`` (``program``: the README's ``mlflow`` command, or by default this Python's) on 127.0.0.1 for the
    store ``tracking_uri`` (not started; ``Server.url`` is where it serves); job runners off, as ``mlflow_server``."""
    port = free_port()
    command = [*program, "ui", "--backend-store-uri", tracking_uri, "--host", "127.0.0.1", "--port", str(port)]
    return Server(command, f"http://127.0.0.1:{port}/health", tmp_path, {**os.environ, **NO_JOB_RUNNERS})


@pytest.fixture
def two_nodes(monkeypatch: pytest.MonkeyPatch) -> Iterator:
    """A real two-node Ray cluster on 127.0.0.1 (``ray.cluster_utils.Cluster``), one CPU each; no dashboard (its
    processes took CPU from the tests beside it)."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray on 127.0.0.1 only
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1, include_dashboard=False)
    cluster.wait_for_nodes()
    yield cluster
    ray.shutdown()
    cluster.shutdown()
