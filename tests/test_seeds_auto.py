"""``seeds=auto`` through the real command line: batches of seeds in one sweep, a rerun that trains nothing, the
report's decision seeds, the same decisions on the Ray backend; and its keys composed and checked."""

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient

from hydra_plugins.ddqn_stability.seeds_sweeper import SeedsSweeper
from src.analysis.sequential import Plan, plan_of
from src.tracking.run_schema import slug
from tests.conftest import CONF

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "seeds=auto",
    "replay.capacity=500,1000",
    "agent.batch_size=10,50",
    "train.episodes=6",
    "hydra.sweeper.seeds.batch=3",
    "hydra.sweeper.seeds.cap=9",
    "hydra.sweeper.seeds.alpha=0.5",  # a loose error rate, so that a tiny sweep decides something
]


def test_seeds_auto_composes_the_seeds_sweeper():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["experiment=paper_grid", "seeds=auto"], return_hydra_config=True)
    assert cfg.hydra.sweeper._target_.endswith("SeedsSweeper")
    assert plan_of(cfg.hydra.sweeper) == Plan(batch=10, cap=100, alpha=0.05)
    assert cfg.hydra.sweeper.params["agent.batch_size"] == "10,50,100,150"
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        plain = compose(config_name="train", overrides=["experiment=paper_grid"], return_hydra_config=True)
    assert plan_of(plain.hydra.sweeper) is None  # the basic sweeper's report has no sequential section


def test_bad_seeds_keys_fail_before_any_run():
    with pytest.raises(ValueError, match="divide cap"):
        SeedsSweeper(params={}, seeds={"batch": 3, "cap": 10})


def run(tmp_path: Path, uri: str, *overrides: str, name: str = "auto") -> str:
    command = [sys.executable, "-m", "src.train", *TINY, *overrides, f"hydra.sweep.dir={tmp_path / name}"]
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    out = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    assert "raised" not in out.stderr, out.stderr[-3000:]  # Hydra turns callback errors into warnings
    return out.stderr + out.stdout


def runs(uri: str) -> dict[str, list]:
    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    found: dict[str, list] = {}
    for r in client.search_runs([experiment.experiment_id], max_results=5000):
        found.setdefault(r.data.tags.get("run_kind"), []).append(r)
    return found


@pytest.mark.slow
def test_seeds_auto_batches_share_one_sweep_resume_and_run_on_ray(tmp_path):
    uri = f"sqlite:///{tmp_path / 'local' / 'mlflow.db'}"
    out = run(tmp_path, uri)
    looks = out.count("seeds=auto, look")
    assert 1 <= looks <= 3
    first = runs(uri)
    (sweep,) = first["sweep"]  # every batch in one sweep run
    jobs = first["job"]
    assert len(jobs) == 4 * 3 * looks and {r.data.tags["sweep_id"] for r in jobs} == {sweep.data.tags["sweep_id"]}
    assert sorted({int(r.data.params["seed"]) for r in jobs}) == list(range(3 * looks))

    verdicts = pd.read_csv(tmp_path / "auto" / "report" / "verdicts.csv")
    assert {"sequential", "decided_at_seeds", "sequential_method", "stagewise_p", "median_unbiased"} <= set(verdicts)
    decided = verdicts.dropna(subset=["decided_at_seeds"])
    assert set(decided["decided_at_seeds"]) <= {3, 6, 9} and (decided["sequential"] != "open").all()
    assert (verdicts.loc[verdicts["decided_at_seeds"].isna(), "sequential"].dropna() == "open").all()
    text = (tmp_path / "auto" / "report" / "report.md").read_text()
    assert "## Seeds added until decided (seeds=auto)" in text
    for _, row in decided.iterrows():
        assert f"| {row['verdict']} | {row['sequential']} | {int(row['decided_at_seeds'])} |" in text
    if looks == 3 and (verdicts["sequential"] == "open").any():
        assert "open at the cap (9 seeds)" in text
    metrics = sweep.data.metrics
    assert any(k.startswith(("decided_at_seeds/", "open/")) for k in metrics)
    parts = verdicts.dropna(subset=["median_unbiased"])  # the parts with a test (df >= 1), claims have none
    assert len(parts) and parts["stagewise_p"].between(0, 1).all()
    for _, row in parts.iterrows():
        assert metrics[f"median_unbiased/{slug(row['verdict'])}"] == pytest.approx(row["median_unbiased"])
        assert metrics[f"stagewise_p/{slug(row['verdict'])}"] == pytest.approx(row["stagewise_p"])

    again = run(tmp_path, uri)  # a rerun: the same looks, nothing trained again, the same decisions
    assert again.count("0 to train") == looks and "agents training" not in again
    assert again.count("seeds=auto, look") == looks
    second = runs(uri)
    assert len(second["sweep"]) == 1 and len(second["job"]) == len(jobs)
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "auto" / "report" / "verdicts.csv"), verdicts)

    pytest.importorskip("ray")
    on_ray = f"sqlite:///{tmp_path / 'ray' / 'mlflow.db'}"
    ray_out = run(tmp_path, on_ray, "hydra.launcher.backend=ray", name="ray")
    assert "on RayBackend" in ray_out and ray_out.count("seeds=auto, look") == looks
    ray_verdicts = pd.read_csv(tmp_path / "ray" / "report" / "verdicts.csv")
    columns = ["verdict", "sequential", "decided_at_seeds"]
    pd.testing.assert_frame_equal(ray_verdicts[columns], verdicts[columns])
