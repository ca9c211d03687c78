"""The grid as a Hydra multirun through the real command line: runs, setups, report, launchers, resume."""

import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_dir
from mlflow.entities import ViewType
from mlflow.tracking import MlflowClient

from src.analysis import metrics
from tests.conftest import CONF, until

ROOT = Path(__file__).resolve().parents[1]
GRID = ["replay.capacity=50,100", "agent.batch_size=10,50", "seed=range(3)", "train.episodes=4"]
GRID_SETUPS = ["cap50-b10", "cap50-b50", "cap100-b10", "cap100-b50"]
pytestmark = pytest.mark.slow


def multirun(tmp_path: Path, uri: str, *overrides: str, name: str = "multirun", wait: bool = True):
    command = [sys.executable, "-m", "src.train", "-m", *GRID, *overrides, f"hydra.sweep.dir={tmp_path / name}"]
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    if not wait:
        return subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = subprocess.run(
        command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600
    )
    assert out.returncode == 0, out.stdout[-3000:]
    assert "raised" not in out.stdout, out.stdout[-3000:]  # Hydra turns callback errors into warnings
    return out.stdout


def runs_by_kind(uri: str) -> dict[str, list]:
    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    runs = client.search_runs([experiment.experiment_id], max_results=5000)
    kinds: dict[str, list] = {}
    for run in runs:
        kinds.setdefault(run.data.tags.get("run_kind"), []).append(run)
    return kinds


def curve(client: MlflowClient, run) -> list[float]:
    return [m.value for m in client.get_metric_history(run.info.run_id, "episode_return")]


def curves_by_job(uri: str) -> dict[tuple, list[float]]:
    client = MlflowClient(uri)
    return {
        (r.data.params["replay.capacity"], r.data.params["agent.batch_size"], r.data.params["seed"]): curve(client, r)
        for r in runs_by_kind(uri)["job"]
        if r.info.status == "FINISHED"
    }


def assert_nested(sweep, setups, jobs, setups_in_order: bool = True, seeds_in_order: bool = True) -> None:
    """Sweep -> setups (FINISHED), in grid order -> each setup's seeds, in seed order, as MLflow's runs table lists
    them (newest first). The order holds for jobs planned together: Hydra's basic and joblib launchers plan one
    job at a time, and a resumed sweep's new seeds start later than its finished ones."""
    sweep_id = sweep.data.tags["sweep_id"]
    assert all(r.data.tags["sweep_id"] == sweep_id for r in setups + jobs)
    listed = [r.info.run_name for r in sorted(setups, key=lambda r: -r.info.start_time)]
    assert sorted(listed) == sorted(GRID_SETUPS)
    assert not setups_in_order or listed == GRID_SETUPS
    assert all(r.data.tags["mlflow.parentRunId"] == sweep.info.run_id and r.info.status == "FINISHED" for r in setups)
    for setup in setups:
        seeds = [r for r in jobs if r.data.tags["mlflow.parentRunId"] == setup.info.run_id]
        listed = sorted(seeds, key=lambda r: -r.info.start_time)
        assert not seeds_in_order or listed == sorted(seeds, key=lambda r: r.data.params["seed"])
    assert len(jobs) == sum(r.data.tags["mlflow.parentRunId"] in {s.info.run_id for s in setups} for r in jobs)


def test_paper_grid_preset_composes():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["experiment=paper_grid"], return_hydra_config=True)
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN"
    assert dict(cfg.hydra.sweeper.params) == {
        "replay.capacity": "range(50,1000,50)",
        "agent.batch_size": "10,50,100,150",
        "seed": "range(10)",
    }
    assert cfg.hydra.launcher._target_.endswith("PopulationLauncher")


def test_population_sweep(tmp_path, tracking_uri):
    out = multirun(tmp_path, tracking_uri)
    assert "jobs finished 12/12" in out
    kinds = runs_by_kind(tracking_uri)
    (sweep,) = kinds["sweep"]
    jobs, setups = kinds["job"], kinds["setup"]
    assert len(jobs) == 12 and len(setups) == 4
    assert all(r.info.status == "FINISHED" for r in jobs + setups + [sweep])
    assert_nested(sweep, setups, jobs)
    assert len({r.data.tags["config_hash"] for r in jobs}) == 12

    client = MlflowClient(tracking_uri)
    for setup in setups:
        members = [r for r in jobs if r.data.tags["mlflow.parentRunId"] == setup.info.run_id]
        assert len(members) == 3
        axes = ("replay.capacity", "agent.batch_size")
        assert all(r.data.params[k] == setup.data.params[k] for k in axes for r in members)
        curves = np.array([curve(client, r) for r in members])
        m = setup.data.metrics
        s_conv = [metrics.convergence_stability(c, 0, 200) for c in curves]
        pairs = metrics.pairwise_experiment_stability(curves, 0, 200)
        assert m["convergence_stability_mean"] == pytest.approx(np.mean(s_conv))
        assert m["convergence_stability_std"] == pytest.approx(np.std(s_conv))
        assert m["experiment_stability"] == pytest.approx(metrics.experiment_stability(curves, 0, 200))
        assert m["experiment_stability_std"] == pytest.approx(pairs.std())
        assert m["learnings_mean"] == pytest.approx(np.mean([metrics.learnings(c, 0, 200) for c in curves]))
        assert m["n_seeds"] == 3

    report = tmp_path / "multirun" / "report"
    table = pd.read_csv(report / "setups.csv")
    assert len(table) == 4 and {"experiment_stability", "convergence_stability_mean"} <= set(table.columns)
    pngs = {p.name for p in report.glob("*.png")}
    assert {"learning_curves.png", "learnings_vs_instability.png", "convergence_stability_vs_capacity_b10.png"} <= pngs
    logged = {a.path for a in client.list_artifacts(sweep.info.run_id, "report")}
    assert "report/setups.csv" in logged and "report/learning_curves.png" in logged
    assert (tmp_path / "multirun" / "0" / ".hydra" / "config.yaml").exists()
    assert (tmp_path / "multirun" / "multirun.yaml").exists()

    # the report again, later, from the command line
    again = subprocess.run(
        [sys.executable, "-m", "src.report", f"mlflow.tracking_uri={tracking_uri}", f"out={tmp_path / 'later'}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr
    assert len(pd.read_csv(tmp_path / "later" / "report" / "setups.csv")) == 4
    assert len(runs_by_kind(tracking_uri)["setup"]) == 4  # updated, not duplicated


@pytest.mark.slow
def test_a_multirun_with_an_invalid_job_tracks_nothing(tmp_path, tracking_uri):
    """The plan refuses the whole multirun before any job run opens, and the sweep run opened at its start is
    deleted with it: no run is left, not even a KILLED or deleted one."""
    command = [sys.executable, "-m", "src.train", "-m", "agent.lr=-1,0.001", "train.episodes=3",
               f"hydra.sweep.dir={tmp_path / 'bad'}"]  # fmt: skip
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking_uri}
    out = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and "agent.lr must be a number > 0, got -1.0" in out.stderr
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    assert client.search_runs([experiment.experiment_id], run_view_type=ViewType.ALL) == []


def test_basic_and_joblib_launchers_give_the_same_jobs(tmp_path):
    results = {}
    for launcher in ("population", "basic", "joblib"):
        uri = f"sqlite:///{tmp_path / launcher / 'mlflow.db'}"
        extra = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else []
        multirun(tmp_path, uri, f"hydra/launcher={launcher}", *extra, name=launcher)
        kinds = runs_by_kind(uri)
        assert len(kinds["job"]) == 12 and len(kinds["setup"]) == 4 and len(kinds["sweep"]) == 1
        in_order = launcher == "population"  # the others plan one job at a time
        assert_nested(kinds["sweep"][0], kinds["setup"], kinds["job"], in_order, in_order)  # joblib's workers too
        assert all(len(c) == 4 for c in curves_by_job(uri).values())  # no metric lost
        results[launcher] = curves_by_job(uri)
    assert results["population"] == results["basic"] == results["joblib"]


def test_interrupted_sweep_resumes(tmp_path, tracking_uri):
    # ≈ 9 s of training in 6 parts one after another: the interrupt lands with most of it still to do.
    slow = ["train.episodes=250", "hydra.launcher.population_size=2", "hydra.launcher.workers=1"]
    # Create the store first: two processes creating one sqlite store race in MLflow's migrations.
    MlflowClient(tracking_uri).search_experiments()
    process = multirun(tmp_path, tracking_uri, *slow, wait=False)

    def jobs_finished() -> int:
        if not MlflowClient(tracking_uri).get_experiment_by_name("ddqn-stability"):
            return 0
        return sum(r.info.status == "FINISHED" for r in runs_by_kind(tracking_uri).get("job", []))

    until(lambda: jobs_finished() >= 2, "2 jobs finished", process)
    process.send_signal(signal.SIGTERM)
    output, _ = process.communicate(timeout=120)
    kinds = runs_by_kind(tracking_uri)
    statuses = Counter(r.info.status for runs in kinds.values() for r in runs)
    assert statuses["RUNNING"] == 0, (statuses, output[-3000:])
    finished_before = sum(r.info.status == "FINISHED" for r in kinds["job"])
    assert 2 <= finished_before < 12, (statuses, output[-3000:])

    out = multirun(tmp_path, tracking_uri, *slow, name="again")
    assert f"{finished_before} jobs already finished" in out
    jobs = runs_by_kind(tracking_uri)["job"]
    finished = Counter(r.data.tags["config_hash"] for r in jobs if r.info.status == "FINISHED")
    assert len(finished) == 12 and set(finished.values()) == {1}
    assert all(r.info.status in ("FINISHED", "KILLED") for r in jobs), Counter(r.info.status for r in jobs)
    kinds = runs_by_kind(tracking_uri)
    (sweep,) = kinds["sweep"]
    assert sweep.info.status == "FINISHED"
    assert_nested(sweep, kinds["setup"], jobs, seeds_in_order=False)  # the setup runs reused, not duplicated


@pytest.mark.parametrize(
    ("moment", "stop"),
    [
        ("] sweep ", signal.SIGINT),  # start-up: the sweep run is open, no job run yet
        ("] Launching ", signal.SIGTERM),  # the job runs opening, the first parts starting
        ("] jobs finished ", signal.SIGINT),  # training, some jobs recorded
        ("] 12 jobs trained, recorded and ended", signal.SIGTERM),  # the setup report
    ],
    ids=["start-up", "launch", "training", "report"],
)
def test_an_interrupt_at_any_moment_loses_nothing(tmp_path, tracking_uri, moment, stop):
    """Ctrl-C or SIGTERM at each moment of a sweep (start-up, training, recording, the report): no run is left
    RUNNING, a finished job's run stays FINISHED, and the same command then finishes each job exactly once. The
    moment is the line the sweep prints there (an event in its output, not a time)."""
    slow = ["train.episodes=40", "hydra.launcher.population_size=4"]
    MlflowClient(tracking_uri).search_experiments()  # create the store first (MLflow's migrations race)
    process = multirun(tmp_path, tracking_uri, *slow, wait=False)
    printed = []
    for line in process.stdout:
        printed.append(line)
        if moment in line:
            break
    process.send_signal(stop)
    output = "".join(printed) + process.communicate(timeout=120)[0]
    kinds = runs_by_kind(tracking_uri) if MlflowClient(tracking_uri).get_experiment_by_name("ddqn-stability") else {}
    statuses = Counter((kind, r.info.status) for kind, runs in kinds.items() for r in runs)
    where = f"{stop.name} after {moment!r} (exit {process.returncode}), {dict(statuses)}:\n{output[-2000:]}"
    assert printed and moment in printed[-1], where  # interrupted there, not after the end
    assert not [r for runs in kinds.values() for r in runs if r.info.status == "RUNNING"], where
    finished = {r.info.run_id for r in kinds.get("job", []) if r.info.status == "FINISHED"}

    multirun(tmp_path, tracking_uri, *slow, name="again")
    kinds = runs_by_kind(tracking_uri)
    jobs = kinds["job"]
    assert Counter(r.info.status for r in jobs) <= Counter(FINISHED=12, KILLED=12), where
    once = Counter(r.data.tags["config_hash"] for r in jobs if r.info.status == "FINISHED")
    assert len(once) == 12 and set(once.values()) == {1}, where
    assert finished <= {r.info.run_id for r in jobs if r.info.status == "FINISHED"}, where
    assert [r.info.status for r in kinds["sweep"]] == ["FINISHED"], where


def test_notebook_runs_headless_on_a_tiny_sweep(tmp_path, tracking_uri, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    multirun(tmp_path, tracking_uri)
    notebook = nbformat.read(ROOT / "notebooks" / "stability_analysis.ipynb", as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code")  # stored clean
    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracking_uri)
    NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    text = "\n".join(
        str(o.get("text", "")) + str(o.get("data", {}).get("text/markdown", ""))
        for cell in notebook.cells
        for o in cell.get("outputs", [])
    )
    assert "12 runs in 4 setups" in text and "Claim 2" in text
    assert any("image/png" in o.get("data", {}) for cell in notebook.cells for o in cell.get("outputs", []))


def generate(module: str, tracking_uri: str, out: Path, batches: str, *arguments: str) -> str:
    """Run a document generator (``python -m src.reproduce`` or ``src.beyond``) on a small grid; its text."""
    extra = f"extra=['seed=range(3)','train.episodes=4','replay.capacity=150,500','agent.batch_size={batches}']"
    command = [sys.executable, "-m", module, f"mlflow.tracking_uri={tracking_uri}", f"out={out}", extra, *arguments]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-3000:] + done.stdout[-3000:]
    text = (out / f"{module.removeprefix('src.').replace('reproduce', 'reproduction')}.md").read_text()
    lists = " ".join(f'"{a}"' for a in [extra, *arguments] if "=[" in a)
    assert f"Generated by `python -m {module} {lists}`" in text  # the command as typed, to run it again
    return text


def test_reproduction_report_on_a_small_grid(tmp_path, tracking_uri):
    text = generate("src.reproduce", tracking_uri, tmp_path, "10,50,150")
    for heading in ("Our values beside the paper's", "The two claims tested", "Sensitivity", "confound"):
        assert heading in text
    assert "0.9545" in text and "| 150 |" in text and "sampling without replacement" in text
    assert (tmp_path / "reproduction" / "learning_curves.png").exists()


def test_beyond_report_on_a_small_grid(tmp_path, tracking_uri):
    study = "study_extra=['train.episodes=4','hydra.sweeper.seeds_per_trial=2','hydra.sweeper.confirm.seeds=3']"
    text = generate("src.beyond", tracking_uri, tmp_path, "10,150", "trials=2", "random_episodes=5", study)
    for heading in ("learning regime", "DQN against Double DQN", "Acrobot-v1", "Learning-aware stability"):
        assert heading in text
    assert text.count("**Verdict") >= 6 and "Study optimising the stable gain objective** (2 completed" in text
    assert (tmp_path / "beyond" / "sconv_dqn_vs_ddqn.png").exists()
