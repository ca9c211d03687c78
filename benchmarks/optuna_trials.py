"""Trials per minute of the Optuna study (10-seed trials of 50 episodes), with and without batching trials
into one population, in the same run. Each uses a fresh temporary MLflow store and Optuna storage.

    python benchmarks/optuna_trials.py [--trials 10]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def study(trials: int, per_batch: int) -> float:
    with tempfile.TemporaryDirectory() as folder:
        env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{folder}/mlflow.db"}
        command = [
            sys.executable, "-m", "src.train", "-m", "hparams_search=stability",
            f"hydra.sweeper.n_trials={trials}", f"hydra.sweeper.trials_per_batch={per_batch}",
            f"hydra.sweeper.storage=sqlite:///{folder}/optuna.db", f"hydra.sweep.dir={folder}/multirun",
        ]  # fmt: skip
        start = time.perf_counter()
        out = subprocess.run(command, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        wall = time.perf_counter() - start
        if out.returncode != 0:
            raise SystemExit(out.stdout[-3000:])
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=10)
    args = parser.parse_args()
    for per_batch in (args.trials, 1):
        wall = study(args.trials, per_batch)
        print(
            f"trials={args.trials} seeds_per_trial=10 episodes=50 trials_per_batch={per_batch} "
            f"wall={wall:.1f}s trials_per_minute={60 * args.trials / wall:.1f}"
        )


if __name__ == "__main__":
    main()
