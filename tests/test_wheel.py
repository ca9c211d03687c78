"""A wheel install, not editable: the console command from any folder, its configs and plugins packaged, the
store in ./mlruns of the working folder, and Hydra's tab completion."""

import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The project's wheel installed into a folder of its own (put first on PYTHONPATH, it shadows the checkout)."""
    folder = tmp_path_factory.mktemp("wheel")
    build = [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-w", str(folder)]
    subprocess.run(build, check=True, capture_output=True)
    (wheel,) = folder.glob("ddqn_stability-*.whl")
    target = folder / "site"
    install = [sys.executable, "-m", "pip", "install", "--no-deps", "--target", str(target), str(wheel)]
    subprocess.run(install, check=True, capture_output=True)
    return target


def command(installed: Path, cwd: Path, *args: str, name: str = "ddqn-stability", **env: str) -> str:
    environment = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    environment |= {"PYTHONPATH": str(installed), **env}
    out = subprocess.run(
        [str(installed / "bin" / name), *args],
        cwd=cwd,
        env=environment,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-3000:]
    return out.stdout


def test_the_console_command_trains_from_any_folder(installed, tmp_path):
    probe = [sys.executable, "-c", "import src; print(src.__file__)"]
    found = subprocess.run(probe, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(installed)}, capture_output=True)
    assert found.stdout.decode().startswith(str(installed))  # the wheel's code runs, not the checkout's
    command(installed, tmp_path, "train.episodes=2")
    command(installed, tmp_path, "-m", "agent.batch_size=10,50", "train.episodes=2")
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}")  # the working folder's store
    runs = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id])
    assert Counter((r.data.tags["run_kind"], r.info.status) for r in runs) == {
        ("job", "FINISHED"): 3,
        ("setup", "FINISHED"): 2,
        ("sweep", "FINISHED"): 1,
    }
    assert (tmp_path / "multirun").is_dir() and not (installed / "mlruns").exists()
    # the report of that sweep, from the same folder's store: its report/ and nothing of Hydra's
    assert "# Stability report" in command(installed, tmp_path, name="ddqn-stability-report")
    assert (tmp_path / "report" / "setups.csv").exists() and not (tmp_path / ".hydra").exists()


def test_configs_and_plugins_are_found_once_and_tab_completion_works(installed, tmp_path):
    assert "| main     | pkg://src.conf " in command(installed, tmp_path, "--info", "searchpath")  # the wheel's conf/
    plugins = command(installed, tmp_path, "--info", "plugins")
    assert plugins.count("PopulationLauncher") == 1 and plugins.count("OptunaSweeper") == 1
    line = "ddqn-stability agent.batch"
    completions = command(installed, tmp_path, "-sc", "query=bash", COMP_LINE=line, COMP_POINT=str(len(line)))
    assert completions.split() == ["agent.batch_size="]
    assert "complete -o nospace -o default -F hydra_bash_completion ddqn-stability" in command(
        installed, tmp_path, "-sc", "install=bash"
    )
    line = "ddqn-stability-report curves."
    query = {"COMP_LINE": line, "COMP_POINT": str(len(line))}
    completions = command(installed, tmp_path, "-sc", "query=bash", name="ddqn-stability-report", **query)
    assert sorted(completions.split()) == ["curves.csv=", "curves.r_max=", "curves.r_min="]
