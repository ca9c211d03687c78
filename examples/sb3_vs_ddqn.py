"""SB3's DQN against this project's Double DQN on CartPole-v1, on the same budget of episodes, by the same
metrics: the runs and the report of docs/sb3_vs_ddqn.md.

    python -m examples.sb3_vs_ddqn OUT [--episodes 100] [--seeds 3] [--docs]

trains this project's DDQN (the paper's settings, ``env=cartpole_v1``; MLflow store OUT/mlruns) and SB3's DQN
(the RL Zoo's tuned CartPole-v1 hyperparameters, SB3 ``Monitor`` files in OUT/sb3), each for ``--episodes``
episodes per seed; writes both as one curve table, OUT/curves.csv (run, seed, algo, step, return), and its report
(``python -m src.report source.kind=table``) in OUT/report; with ``--docs``, copies the table and the report to
docs/sb3_vs_ddqn/.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd

from examples.sb3_dqn import ENV_ID, train_dqn
from src.sources.read import SourceSpec, read
from src.tracking.connection import client_for

DOCS = Path(__file__).resolve().parents[1] / "docs" / "sb3_vs_ddqn"
SB3_SEED_OFFSET = 100  # another codebase's seed 0 shares no random numbers with ours: distinct seeds, Welch's test
# rl-baselines3-zoo, hyperparams/dqn.yml, CartPole-v1 (its budget: 5e4 steps)
ZOO = dict(
    learning_rate=2.3e-3,
    batch_size=64,
    buffer_size=100_000,
    learning_starts=1000,
    gamma=0.99,
    target_update_interval=10,
    train_freq=256,
    gradient_steps=128,
    exploration_fraction=0.16,
    exploration_final_eps=0.04,
    policy_kwargs=dict(net_arch=[256, 256]),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--docs", action="store_true", help="copy the table and report to docs/sb3_vs_ddqn/")
    args = parser.parse_args()
    out = args.out.resolve()
    uri = f"sqlite:///{out / 'mlruns' / 'mlflow.db'}"
    seeds = range(args.seeds)
    train = [sys.executable, "-m", "src.train", "-m", "env=cartpole_v1", f"train.episodes={args.episodes}"]
    train += [f"seed={','.join(map(str, seeds))}", f"mlflow.tracking_uri={uri}", f"hydra.sweep.dir={out / 'multirun'}"]
    subprocess.run(train, check=True)
    for seed in (SB3_SEED_OFFSET + s for s in seeds):
        train_dqn(out / "sb3" / f"seed{seed}", seed, 500 * args.episodes, args.episodes, **ZOO)
    ours = read(SourceSpec("mlflow", experiment="ddqn-stability", filter="tags.run_kind = 'job'"), client_for(uri))
    theirs = read(SourceSpec("monitor", path=[str(out / "sb3")]))
    columns = ["run", "seed", "step", "return"]
    table = pd.concat(
        [
            ours.table[columns].assign(algo="DDQN (this project)"),
            theirs.table[columns].assign(algo="SB3 DQN (RL Zoo)", step=lambda t: t.groupby("run").cumcount() + 1),
        ]
    )
    table[["run", "seed", "algo", "step", "return"]].to_csv(out / "curves.csv", index=False)
    report = [sys.executable, "-m", "src.report", "source.kind=table", f"source.path={out / 'curves.csv'}"]
    subprocess.run([*report, f"curves.env_id={ENV_ID}", "source.import_runs=false", f"out={out}"], check=True)
    if args.docs:
        shutil.copytree(out / "report", DOCS, dirs_exist_ok=True)
        shutil.copy(out / "curves.csv", DOCS)


if __name__ == "__main__":
    main()
