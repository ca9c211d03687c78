"""Stable-Baselines3 DQN on CartPole-v1, logged as SB3 users log it: a ``Monitor`` file and SB3's TensorBoard
logger per run; and a plain loop that logs its runs to MLflow directly. The runs of docs/your_own_runs.md and of
the SB3 test (tests/test_sources.py).

    python -m examples.sb3_dqn OUT [--steps 3000] [--seeds 0 1 2] [--lr 0.0001 0.001] [--episodes N]

writes OUT/monitor/lr=<lr>/seed<seed>/monitor.csv and OUT/tb/lr=<lr>/seed<seed>_1/events.out.tfevents.*
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import mlflow
import numpy as np

ENV_ID = "CartPole-v1"


SHORT_RUNS = dict(learning_starts=200, exploration_fraction=0.3, target_update_interval=250)  # few thousand steps


def train_dqn(
    monitor: Path, seed: int, steps: int, episodes: int | None = None, tensorboard: Path | None = None, **settings
) -> None:
    """One SB3 DQN run on CartPole-v1 with SB3's defaults but ``settings``: a Monitor file in the folder
    ``monitor``, SB3's TensorBoard logger into the folder ``tensorboard`` (its parent and name are SB3's
    ``tensorboard_log`` and ``tb_log_name``; SB3 appends ``_1``); ``steps`` environment steps, or until
    ``episodes`` episodes (SB3's ``StopTrainingOnMaxEpisodes``). On one thread: a small MLP trains faster so."""
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)
    monitor.mkdir(parents=True, exist_ok=True)
    env = Monitor(gym.make(ENV_ID), str(monitor))
    logs = dict(tensorboard_log=str(tensorboard.parent)) if tensorboard else {}
    model = DQN("MlpPolicy", env, seed=seed, device="cpu", **logs, **settings)
    stop = StopTrainingOnMaxEpisodes(episodes) if episodes else None
    name = tensorboard.name if tensorboard else "DQN"
    model.learn(total_timesteps=steps, callback=stop, tb_log_name=name, log_interval=1)
    env.close()


def train_run(out: Path, lr: float, seed: int, steps: int, episodes: int | None = None) -> None:
    """One run of the sweep over the learning rate: OUT/monitor/lr=<lr>/seed<seed>, OUT/tb/lr=<lr>/seed<seed>_1."""
    setting = f"lr={lr:g}"
    monitor, tensorboard = out / "monitor" / setting / f"seed{seed}", out / "tb" / setting / f"seed{seed}"
    train_dqn(monitor, seed, steps, episodes, tensorboard, learning_rate=lr, **SHORT_RUNS)


def plain_loop(tracking_uri: str, experiment: str, seeds: Sequence[int], episodes: int = 40) -> list[str]:
    """A loop without SB3 that logs each episode's return to MLflow itself (``mlflow.log_metric``): a greedy
    policy on the pole's angle with a share ``noise`` of random actions, for two noise levels and each seed."""
    mlflow.set_tracking_uri(tracking_uri)
    mlflow.set_experiment(experiment)
    run_ids = []
    for noise in (0.1, 0.5):
        for seed in seeds:
            rng = np.random.default_rng(seed)
            env = gym.make(ENV_ID)
            with mlflow.start_run(run_name=f"noise{noise}-s{seed}") as run:
                mlflow.log_params({"noise": noise, "seed": seed})
                for episode in range(1, episodes + 1):
                    obs, _ = env.reset(seed=seed * 1000 + episode)
                    total, done = 0.0, False
                    while not done:
                        action = int(rng.integers(2)) if rng.random() < noise else int(obs[2] + obs[3] > 0)
                        obs, reward, terminated, truncated, _ = env.step(action)
                        total, done = total + float(reward), terminated or truncated
                    mlflow.log_metric("episode_return", total, step=episode)
                run_ids.append(run.info.run_id)
            env.close()
    return run_ids


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--lr", type=float, nargs="+", default=[1e-4, 1e-3])
    parser.add_argument("--episodes", type=int, help="stop each run after this many episodes")
    args = parser.parse_args()
    for lr in args.lr:
        for seed in args.seeds:
            train_run(args.out, lr, seed, args.steps, args.episodes)


if __name__ == "__main__":
    main()
