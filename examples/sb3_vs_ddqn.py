"""SB3's DQN against this project's Double DQN on CartPole-v1, on the RL Zoo's budget of environment steps, by the
same metrics: the runs and the report of docs/sb3_vs_ddqn.md.

    python -m examples.sb3_vs_ddqn OUT [--steps 50000] [--ddqn-episodes 600] [--seeds 10] [--docs]

trains SB3's DQN (the RL Zoo's tuned CartPole-v1 hyperparameters, SB3 ``Monitor`` files in OUT/sb3) for ``--steps``
environment steps per seed, and this project's DDQN (the paper's settings, ``env=cartpole_v1``; MLflow store
OUT/mlruns) for ``--ddqn-episodes`` episodes, its budget's unit, enough for every seed to pass ``--steps``; writes
both as one curve table on environment steps, each run cut at ``--steps``, OUT/curves.csv (run, seed, algo,
environment_steps, return), and its report (``python -m src.report source.kind=table curves.axis=steps``) in
OUT/report; with ``--docs``, copies the table and the report to docs/sb3_vs_ddqn/.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd

from examples.sb3_dqn import ENV_ID, train_dqn
from src.sources.read import SourceSpec, read
from src.tracking.connection import client_for

DOCS = Path(__file__).resolve().parents[1] / "docs" / "sb3_vs_ddqn"
SB3_SEED_OFFSET = 100  # another codebase's seed 0 shares no random numbers with ours: distinct seeds, Welch's test
# rl-baselines3-zoo, hyperparams/dqn.yml, CartPole-v1 (its budget: n_timesteps 5e4)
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
COLUMNS = ["run", "seed", "algo", "environment_steps", "return"]


def _sb3_run(out: Path, seed: int, steps: int) -> None:
    train_dqn(out / "sb3" / f"seed{seed}", seed, steps, None, **ZOO)


def ddqn_table(uri: str) -> pd.DataFrame:
    """This project's job runs in the store ``uri`` as curve rows at the environment steps done by each episode's
    end (the running sum of its ``episode_length`` curve)."""
    client = client_for(uri)
    jobs = dict(experiment="ddqn-stability", filter="tags.run_kind = 'job'")
    returns = read(SourceSpec("mlflow", **jobs), client).table
    lengths = read(SourceSpec("mlflow", **jobs, metric="episode_length"), client).table
    merged = returns.merge(lengths[["run", "step", "return"]], on=["run", "step"], suffixes=("", "_length"))
    merged["environment_steps"] = merged.groupby("run")["return_length"].cumsum()
    return merged.assign(algo="DDQN (this project)")[COLUMNS]


def sb3_table(folder: Path) -> pd.DataFrame:
    """SB3's Monitor files under ``folder`` as curve rows at the environment steps done by each episode's end."""
    table = read(SourceSpec("monitor", path=[str(folder)])).table
    return table.assign(algo="SB3 DQN (RL Zoo)", environment_steps=table["step"])[COLUMNS]


def write_report(out: Path, uri: str, steps: int, docs: bool) -> None:
    """Both algos' runs as one curve table, each cut at ``steps``, OUT/curves.csv, and its report in OUT/report;
    ``docs``: copied to docs/sb3_vs_ddqn/."""
    table = pd.concat([ddqn_table(uri), sb3_table(out / "sb3")])
    short = table.groupby("run")["environment_steps"].max().loc[lambda last: last < steps * 0.98]
    if len(short):
        raise SystemExit(f"runs that did not reach {steps} steps (raise --ddqn-episodes): {sorted(short.index)}")
    table[table["environment_steps"] <= steps].to_csv(out / "curves.csv", index=False)
    report = [sys.executable, "-m", "src.report", "source.kind=table", f"source.path={out / 'curves.csv'}"]
    report += ["source.step_column=environment_steps", "curves.axis=steps", f"curves.env_id={ENV_ID}"]
    report += ["source.import_runs=false", f"out={out}"]
    subprocess.run(report, check=True)
    if docs:
        shutil.copytree(out / "report", DOCS, dirs_exist_ok=True)
        shutil.copy(out / "curves.csv", DOCS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--steps", type=int, default=50_000, help="environment steps per run (the Zoo's budget)")
    parser.add_argument("--ddqn-episodes", type=int, default=600, help="DDQN's budget: enough to pass --steps")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--docs", action="store_true", help="copy the table and report to docs/sb3_vs_ddqn/")
    args = parser.parse_args()
    out = args.out.resolve()
    uri = f"sqlite:///{out / 'mlruns' / 'mlflow.db'}"
    seeds = range(args.seeds)
    train = [sys.executable, "-m", "src.train", "-m", "env=cartpole_v1", f"train.episodes={args.ddqn_episodes}"]
    train += [f"seed={','.join(map(str, seeds))}", f"mlflow.tracking_uri={uri}", f"hydra.sweep.dir={out / 'multirun'}"]
    subprocess.run(train, check=True)
    with ProcessPoolExecutor(2) as pool:  # SB3 trains one run per process, on one thread each
        list(pool.map(_sb3_run, [out] * len(seeds), [SB3_SEED_OFFSET + s for s in seeds], [args.steps] * len(seeds)))
    write_report(out, uri, args.steps, args.docs)


if __name__ == "__main__":
    main()
