"""Stability per setup, read back from the job runs in MLflow: setup runs, a CSV table and the paper's figures.

    python -m src.report [--sweep-id ID] [--experiment NAME] [--tracking-uri URI] [--out DIR]

Without ``--sweep-id`` the latest sweep of the experiment is reported. A setup is
every param but the seed; the paper's figures 5-9 and 1-2 are drawn where the sweep
has the grid points they need.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd
from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient

from src import metrics
from src.figures import learning_curves, learnings_vs_instability, stability_lines
from src.sweep import search_all
from src.tracking import open_experiment, retry, tracking_uri

log = logging.getLogger(__name__)
NOT_SETUP = ("seed", "mlflow.")  # params that do not define a setup
CURVE = "episode_return"


def episode_returns(client: MlflowClient, run_ids: list[str]) -> dict[str, np.ndarray]:
    """Each run's return curve, ordered by episode; in bulk where the store allows it."""
    store = client._tracking_client.store
    curves: dict[str, list[tuple[int, float]]] = {run_id: [] for run_id in run_ids}
    if hasattr(store, "get_metric_history_bulk"):
        for start in range(0, len(run_ids), 200):
            chunk = run_ids[start : start + 200]
            for row in store.get_metric_history_bulk(chunk, CURVE, max_results=10**9):
                curves[row.run_id].append((row.step, row.value))
    else:
        for run_id in run_ids:
            curves[run_id] = [(m.step, m.value) for m in client.get_metric_history(run_id, CURVE)]
    return {run_id: np.array([v for _, v in sorted(points)]) for run_id, points in curves.items()}


def job_table(client: MlflowClient, experiment_id: str, sweep_id: str) -> pd.DataFrame:
    """One row per FINISHED job run of the sweep: its params, setup key and return curve."""
    runs = search_all(client, experiment_id, f"tags.sweep_id = '{sweep_id}' and tags.run_kind = 'job'")
    runs = [r for r in runs if r.info.status == "FINISHED"]
    if not runs:
        raise ValueError(f"sweep {sweep_id} has no finished job runs in experiment {experiment_id}")
    curves = episode_returns(client, [r.info.run_id for r in runs])
    rows = []
    for r in runs:
        setup = {k: v for k, v in r.data.params.items() if not k.startswith(NOT_SETUP)}
        rows.append(
            {
                "run_id": r.info.run_id,
                "seed": int(r.data.params["seed"]),
                "setup": hashlib.sha1(repr(sorted(setup.items())).encode()).hexdigest()[:12],
                "params": setup,
                "returns": curves[r.info.run_id],
            }
        )
    return pd.DataFrame(rows)


def setup_metrics(curves: np.ndarray, r_min: float, r_max: float) -> dict[str, float]:
    """The paper's metrics of one setup: mean and std over seeds, experiment stability over seed pairs."""
    s_conv = np.array([metrics.convergence_stability(c, r_min, r_max) for c in curves])
    learn = np.array([metrics.learnings(c, r_min, r_max) for c in curves])
    out = {
        "convergence_stability_mean": float(s_conv.mean()),
        "convergence_stability_std": float(s_conv.std()),
        "learnings_mean": float(learn.mean()),
        "learnings_std": float(learn.std()),
        "mean_return": float(curves.mean()),
        "n_seeds": float(len(curves)),
    }
    if len(curves) >= 2:
        pairs = metrics.pairwise_experiment_stability(curves, r_min, r_max)
        out |= {"experiment_stability": float(pairs.mean()), "experiment_stability_std": float(pairs.std())}
    return out


def report(uri: str, experiment_id: str, sweep_id: str, out_dir: str | None = None) -> pd.DataFrame:
    """Aggregate a sweep: a setup run per setup (child of the sweep run), setups.csv and the figures."""
    start = time.perf_counter()
    client = MlflowClient(uri)
    (sweep_run,) = search_all(client, experiment_id, f"tags.sweep_id = '{sweep_id}' and tags.run_kind = 'sweep'")
    jobs = job_table(client, experiment_id, sweep_id)
    existing = {
        r.data.tags.get("setup"): r.info.run_id
        for r in search_all(client, experiment_id, f"tags.sweep_id = '{sweep_id}' and tags.run_kind = 'setup'")
    }
    rows = []
    for setup, group in jobs.groupby("setup", sort=False):
        params = group["params"].iloc[0]
        r_min, r_max = float(params["env.r_min"]), float(params["env.r_max"])
        curves = np.stack(group.sort_values("seed")["returns"].to_list())
        values = setup_metrics(curves, r_min, r_max)
        run_id = existing.get(setup)
        if run_id is None:
            tags = {
                "run_kind": "setup",
                "sweep_id": sweep_id,
                "setup": setup,
                "mlflow.parentRunId": sweep_run.info.run_id,
            }
            run_id = retry(client.create_run, experiment_id, tags=tags).info.run_id
            retry(client.log_batch, run_id, params=[Param(k, v) for k, v in params.items()])
        now = int(time.time() * 1000)
        retry(client.log_batch, run_id, metrics=[Metric(k, v, now, 0) for k, v in values.items()])
        retry(client.set_terminated, run_id, "FINISHED")
        rows.append({"setup": setup, **params, **values, "seeds": ",".join(map(str, sorted(group["seed"])))})
    table = pd.DataFrame(rows)
    folder = Path(out_dir or ".") / "report"
    folder.mkdir(parents=True, exist_ok=True)
    params = [c for c in jobs["params"].iloc[0] if c not in ("replay.capacity", "agent.batch_size")]
    constant = [c for c in params if c in table and table[c].nunique() == 1 and len(table) > 1]
    table.drop(columns=constant).to_csv(folder / "setups.csv", index=False)  # tidy: what varies, and the metrics
    draw_figures(table, jobs, folder)
    retry(client.log_artifacts, sweep_run.info.run_id, str(folder), "report")
    log.info(
        "report of sweep %s: %d setups, %d jobs in %.1fs -> %s",
        sweep_id,
        len(table),
        len(jobs),
        time.perf_counter() - start,
        folder,
    )
    return table


def draw_figures(table: pd.DataFrame, jobs: pd.DataFrame, folder: Path) -> None:
    """Figures 5 and 7 (vs minibatch at capacity 500), 6 and 8 (vs capacity at minibatch 10 and 50), 9, 1-2."""
    table = table.assign(capacity=table["replay.capacity"].astype(int), batch=table["agent.batch_size"].astype(int))
    metric_pairs = [("convergence_stability", "convergence_stability_mean"), ("experiment_stability", None)]
    for name, mean_column in metric_pairs:
        mean_column = mean_column or name
        if mean_column not in table:
            continue
        at_500 = table[table["capacity"] == 500]
        if at_500["batch"].nunique() >= 2:
            stability_lines(at_500, "batch", mean_column, f"{name}_vs_minibatch.png", folder, "minibatch size")
        for batch in (10, 50):
            lines = table[table["batch"] == batch]
            if lines["capacity"].nunique() >= 2:
                stability_lines(
                    lines, "capacity", mean_column, f"{name}_vs_capacity_b{batch}.png", folder, "replay buffer size"
                )
    learnings_vs_instability(table, folder / "learnings_vs_instability.png")
    preferred = table[(table["capacity"] == 500) & (table["batch"] == 10)]
    setup = (preferred if len(preferred) else table).iloc[0]["setup"]
    seeds = jobs[jobs["setup"] == setup].sort_values("seed")
    learning_curves(np.stack(seeds["returns"].to_list()), seeds["seed"].to_list(), folder / "learning_curves.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sweep-id")
    parser.add_argument("--experiment", default="ddqn-stability")
    parser.add_argument("--tracking-uri")
    parser.add_argument("--out", default=".")
    args = parser.parse_args()
    uri = tracking_uri(args.tracking_uri)
    client, experiment_id = open_experiment(uri, args.experiment)
    sweep_id = args.sweep_id
    if sweep_id is None:
        sweeps = client.search_runs([experiment_id], "tags.run_kind = 'sweep'", order_by=["attributes.start_time DESC"])
        if not sweeps:
            raise SystemExit(f"no sweep in experiment {args.experiment!r}")
        sweep_id = sweeps[0].data.tags["sweep_id"]
    table = report(uri, experiment_id, sweep_id, args.out)
    print(table.drop(columns=["setup"]).to_string(index=False))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    main()
