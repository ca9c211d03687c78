"""Hydra's contract through the real command line: a plain app on the population launcher, and the order of
the callbacks around a batched job's training and recording."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def run(command: list[str], env: dict | None = None) -> str:
    out = subprocess.run(
        command, cwd=ROOT, env={**os.environ, **(env or {})}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-3000:]
    assert "raised" not in out.stdout, out.stdout[-3000:]  # Hydra turns callback errors into warnings
    return out.stdout


def test_a_plain_hydra_app_runs_one_job_at_a_time_through_its_task_function(tmp_path):
    out = run([sys.executable, "-m", "tests.apps.plain", "-m", "x=1,2,3", f"hydra.sweep.dir={tmp_path}"])
    assert "one at a time (the task function offers no batched path)" in out
    events = (tmp_path / "events.txt").read_text().splitlines()
    assert events == [
        line
        for k in range(3)
        for line in (f"start {k} x={k + 1}", f"task {k}", f"end {k} COMPLETED value={(k + 1) * 10}")
    ]
    for k in range(3):
        assert (tmp_path / str(k) / ".hydra" / "config.yaml").read_text().strip() == f"x: {k + 1}"


def test_batched_jobs_start_before_training_and_end_after_their_run_is_recorded(tmp_path, tracking_uri):
    out = run(
        [
            sys.executable, "-m", "src.train", "-m", "seed=0,1,2", "agent.batch_size=10,50", "train.episodes=3",
            "replay.capacity=50", f"hydra.sweep.dir={tmp_path}",
            "+hydra.callbacks.events._target_=tests.apps.plain.EventLog", "+hydra.callbacks.events.runs=true",
        ],
        env={"MLFLOW_TRACKING_URI": tracking_uri},
    )  # fmt: skip
    assert "as populations" in out
    events = (tmp_path / "events.txt").read_text().splitlines()
    starts = [e for e in events if e.startswith("start")]
    ends = [e for e in events if e.startswith("end")]
    assert len(starts) == len(ends) == 6
    assert all(e.endswith("run=RUNNING trained=False") for e in starts), starts
    assert all(e.endswith("COMPLETED run=FINISHED episodes=3") for e in ends), ends
    for k in range(6):
        assert events.index(next(e for e in starts if e.split()[1] == str(k))) < events.index(
            next(e for e in ends if e.split()[1] == str(k))
        )
        hydra_yaml = (tmp_path / str(k) / ".hydra" / "hydra.yaml").read_text()
        assert f"num: {k}" in hydra_yaml and "override_dirname: agent.batch_size=" in hydra_yaml


def test_each_plugin_is_listed_once(tmp_path):
    """Hydra's plugin scan finds the plugins (no registration by the app), from any working directory."""
    out = subprocess.run(
        [sys.executable, "-m", "src.train", "--info", "plugins"], cwd=tmp_path, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    listed = [line.strip() for line in out.stdout.splitlines()]
    assert listed.count("PopulationLauncher") == 1 and listed.count("OptunaSweeper") == 1, out.stdout


@pytest.mark.parametrize(
    "entry",
    [
        ["-m", "src.train"],
        ["-m", "src.evaluate"],
        ["-m", "src.report"],
        ["-c", "import sys; from src.train import main; sys.argv[0] = 'ddqn-stability'; main()"],
    ],
    ids=["train", "evaluate", "report", "console-command"],
)
def test_a_checkout_reads_the_configs_of_its_top_level_conf(tmp_path, entry):
    """``python -m`` (Hydra sees a file) and the console command (Hydra sees the module ``src.train``) both read
    the checkout's ``conf/``, from any working directory: the one copy of the configs."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, *entry, "--info", "searchpath"], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert f"| main     | file://{ROOT / 'conf'} " in out.stdout and "pkg://src.conf" not in out.stdout, out.stdout


@pytest.mark.parametrize(
    ("module", "line", "expected"),
    [
        ("src.report", "ddqn-stability-report curves.r", ["curves.r_max=", "curves.r_min="]),
        (
            "src.reproduce",
            "ddqn-stability-reproduce mlflow.",
            ["mlflow.experiment=", "mlflow.server_patience=", "mlflow.tracking_uri="],
        ),
        ("src.beyond", "ddqn-stability-beyond tr", ["trials="]),
    ],
)
def test_every_command_completes_its_own_keys(tmp_path, module, line, expected):
    """Hydra's tab completion (what ``-sc install=bash`` wires to the console commands) for the commands that
    took argparse flags before."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COMP_LINE": line, "COMP_POINT": str(len(line))}
    out = subprocess.run(
        [sys.executable, "-m", module, "-sc", "query=bash"], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert sorted(out.stdout.split()) == expected
