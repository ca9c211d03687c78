"""A shared tracking server behind MLflow's basic-auth app (docs/scaling.md's recipe): no one in without credentials,
the sweep stops before training with a message saying what is missing, credentials come only from the environment
or MLflow's credentials file, and none is ever recorded or logged."""

import base64
import json
import os
import secrets
import subprocess
import sys
import urllib.error
import urllib.request
from collections import Counter
from pathlib import Path

import pytest
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import PERMISSION_DENIED, UNAUTHENTICATED

from src.engine.kernels import cache_dir
from src.tracking.credentials import CREDENTIALS_FROM, TrackingAccessError, access_error, refuse_url_credentials
from tests.conftest import free_port, mlflow_server
from tests.test_sweep import GRID, ROOT

ADMIN, ADMIN_PASSWORD = "admin", "admin-" + secrets.token_hex(8)
USER, PASSWORD = "trainer", "trainer-" + secrets.token_hex(8)


def test_credentials_in_a_tracking_url_are_refused_without_echoing_them():
    with pytest.raises(ValueError, match="MLFLOW_TRACKING_USERNAME") as refused:
        refuse_url_credentials(f"http://{USER}:{PASSWORD}@mlflow-host:5000")
    assert PASSWORD not in str(refused.value)
    refuse_url_credentials("http://mlflow-host:5000")  # no credentials: fine
    refuse_url_credentials("postgresql://ddqn@db-host/mlflow")  # a database URL is not a server's


@pytest.mark.parametrize(
    ("status", "env", "file", "says"),
    [
        (401, {}, "", "none were given"),
        (401, {}, "[other]\nmlflow_tracking_username = x\n", "none were given"),
        (401, {"MLFLOW_TRACKING_USERNAME": USER}, "", "rejected the credentials"),
        (401, {}, f"[mlflow]\nmlflow_tracking_username = {USER}\n", "rejected the credentials"),
        (403, {"MLFLOW_TRACKING_USERNAME": USER}, "", "does not let this user"),
    ],
)
def test_a_refusal_says_what_is_missing(status, env, file, says, monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))  # MLflow's credentials file: ~/.mlflow/credentials
    if file:
        (tmp_path / ".mlflow").mkdir()
        (tmp_path / ".mlflow" / "credentials").write_text(file)
    monkeypatch.delenv("MLFLOW_TRACKING_USERNAME", raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    error = access_error("http://127.0.0.1:5000", MlflowException("refused", error_code=_CODES[status]))
    assert isinstance(error, TrackingAccessError) and says in str(error)
    assert (CREDENTIALS_FROM in str(error)) == (says == "none were given")
    assert access_error("http://127.0.0.1:5000", MlflowException("down")) is None


_CODES = {401: UNAUTHENTICATED, 403: PERMISSION_DENIED}


def _call(url: str, path: str, body: dict | None = None, user: tuple[str, str] | None = None, **headers):
    """The HTTP status and JSON answer of one request to the server (GET, or POST of ``body`` as JSON)."""
    request = urllib.request.Request(url + path, data=None if body is None else json.dumps(body).encode())
    request.add_header("Content-Type", "application/json")
    if user is not None:
        request.add_header("Authorization", "Basic " + base64.b64encode(":".join(user).encode()).decode())
    for key, value in headers.items():
        request.add_header(key, value)
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read() or b"{}")
    except urllib.error.HTTPError as error:
        return error.code, None


def _request(*args, **headers) -> int:
    return _call(*args, **headers)[0]


@pytest.fixture
def auth_server(tmp_path):
    """The recipe's server on 127.0.0.1: basic auth (no permission by default), host and CORS protection for its
    own address only, a secret key, and a user ``trainer`` made by the admin."""
    port = free_port()
    address = f"127.0.0.1:{port}"
    config = tmp_path / "basic_auth.ini"
    config.write_text(
        f"[mlflow]\ndefault_permission = NO_PERMISSIONS\ndatabase_uri = sqlite:///{tmp_path / 'auth.db'}\n"
        f"admin_username = {ADMIN}\nauthorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
    )
    env = {
        **os.environ,
        "MLFLOW_AUTH_CONFIG_PATH": str(config),
        "MLFLOW_AUTH_ADMIN_PASSWORD": ADMIN_PASSWORD,
        "MLFLOW_FLASK_SERVER_SECRET_KEY": secrets.token_hex(32),
    }
    options = ["--app-name", "basic-auth", "--allowed-hosts", address, "--cors-allowed-origins", f"http://{address}"]
    with mlflow_server(tmp_path, *options, port=port, env=env) as server:
        user = {"username": USER, "password": PASSWORD}
        assert _request(server.url, "/api/2.0/mlflow/users/create", user, (ADMIN, ADMIN_PASSWORD)) == 200
        yield server.url


def _sweep(tmp_path: Path, url: str, name: str, grid: list[str] = GRID, **env: str) -> subprocess.CompletedProcess:
    """The ``grid``'s multirun against ``url`` with only ``env``'s credentials (HOME has no credentials file)."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_TRACKING_")}
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    command = [sys.executable, "-m", "src.train", "-m", *grid, f"hydra.sweep.dir={tmp_path / name}"]
    return subprocess.run(
        command,
        cwd=ROOT,
        env={**base, "HOME": str(home), "DDQN_STABILITY_CACHE": str(cache_dir()), "MLFLOW_TRACKING_URI": url, **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=600,
    )


def _runs(url: str) -> list:
    """Every run of the sweeps' experiment on the server, read as the admin (none if it does not exist)."""
    admin = (ADMIN, ADMIN_PASSWORD)
    status, found = _call(url, "/api/2.0/mlflow/experiments/get-by-name?experiment_name=ddqn-stability", user=admin)
    if status == 404:
        return []
    body = {"experiment_ids": [found["experiment"]["experiment_id"]], "max_results": 1000}
    return _call(url, "/api/2.0/mlflow/runs/search", body, admin)[1].get("runs", [])


@pytest.mark.slow
def test_the_auth_server_lets_no_one_in_without_credentials(tmp_path, auth_server):
    url = auth_server
    search = "/api/2.0/mlflow/experiments/search?max_results=1"
    assert _request(url, search) == 401
    assert _request(url, search, user=(USER, PASSWORD)) == 200
    assert _request(url, search, user=(USER, PASSWORD), Host="evil.example.com") == 403  # DNS rebinding
    created = {"name": "cross-site"}
    assert (
        _request(url, "/api/2.0/mlflow/experiments/create", created, (USER, PASSWORD), Origin="http://evil.example")
        == 403
    )

    for name, env, says in [
        ("anonymous", {}, "asks for credentials and none were given"),
        ("wrong", {"MLFLOW_TRACKING_USERNAME": USER, "MLFLOW_TRACKING_PASSWORD": "not-" + PASSWORD}, "rejected"),
    ]:
        refused = _sweep(tmp_path, url, name, **env)
        assert refused.returncode != 0 and says in refused.stdout, refused.stdout[-3000:]
        assert "Traceback" not in refused.stdout and "error: " in refused.stdout  # one message (src.cli)
        assert "agents training" not in refused.stdout  # stopped before any agent trained
        assert not [p for p in (tmp_path / name).glob("*") if p.is_dir()], "a job started"
    in_url = url.replace("http://", f"http://{USER}:{PASSWORD}@")
    refused = _sweep(tmp_path, in_url, "in-url")
    assert refused.returncode != 0 and "holds credentials" in refused.stdout, refused.stdout[-3000:]
    assert PASSWORD not in refused.stdout
    assert _runs(url) == []  # nothing was recorded

    # 2 setups x 2 seeds: the server checks the password on every request (a slow hash by design)
    small = ["replay.capacity=50,100", "agent.batch_size=10", "seed=range(2)", "train.episodes=4"]
    credentials = {"MLFLOW_TRACKING_USERNAME": USER, "MLFLOW_TRACKING_PASSWORD": PASSWORD}
    done = _sweep(tmp_path, url, "trainer", small, **credentials)
    assert done.returncode == 0, done.stdout[-3000:]
    runs = _runs(url)
    kinds = Counter((_tag(r, "run_kind"), r["info"]["status"]) for r in runs)
    assert kinds == {("job", "FINISHED"): 4, ("setup", "FINISHED"): 2, ("sweep", "FINISHED"): 1}
    assert {_tag(r, "mlflow.user") for r in runs} <= {USER, os.environ.get("USER", USER)}
    recorded = json.dumps(runs)  # names, params, tags, metrics of every run
    files = [p for p in tmp_path.rglob("*") if p.is_file() and p.suffix in {".yaml", ".log", ".md", ".csv", ".json"}]
    assert any(".hydra" in p.parts for p in files) and any("server-artifacts" in p.parts for p in files)
    for secret in (PASSWORD, ADMIN_PASSWORD):
        assert secret not in recorded and secret not in done.stdout
        assert not [p for p in files if secret in p.read_text(errors="replace")]


def _tag(run: dict, key: str) -> str | None:
    return next((t["value"] for t in run["data"].get("tags", []) if t["key"] == key), None)
