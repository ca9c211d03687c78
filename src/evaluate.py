"""Entry point: ``python -m src.evaluate run_id=ID episodes=N video=true`` replays a job's saved agent.

It loads the run's final online network (``src.agents``), plays greedy, seeded episodes of the run's env
(episode k resets with ``seed + k``), and logs them as an evaluation child run of the job run: per-episode
``eval_return`` and ``eval_length``, their summary (``eval_mean_return``, ...) and, with ``video=true``, the
first ``video_episodes`` episodes as MP4s from gymnasium's ``RecordVideo`` (artifact ``videos/``).
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import hydra
import numpy as np
import torch
from mlflow import MlflowClient
from mlflow.entities import Metric
from omegaconf import DictConfig

from src.agents import load_agent
from src.cli import run_command
from src.config.location import CONFIG_PATH
from src.engine.envs import quiet_versions
from src.tracking.connection import store_uri, ui_link
from src.tracking.provenance import base_tags
from src.tracking.run_schema import RunKind, Tag
from src.tracking.runs import Record, Tracker, now_ms, summary_metrics
from src.tracking.sqlstore import NewRun

log = logging.getLogger(__name__)


@dataclass
class Evaluation:
    run_id: str  # the evaluation run
    returns: np.ndarray
    lengths: np.ndarray

    @property
    def summary(self) -> dict[str, float]:
        return {
            "eval_mean_return": float(self.returns.mean()),
            "eval_std_return": float(self.returns.std()),
            "eval_min_return": float(self.returns.min()),
            "eval_max_return": float(self.returns.max()),
            "eval_mean_length": float(self.lengths.mean()),
        }


def make_env(config: dict, video_folder: Path | None, video_episodes: int) -> gym.Env:
    """The job's env with its episode limit; recording its first ``video_episodes`` episodes into
    ``video_folder`` if one is given."""
    env_cfg = config["env"]
    limit = {} if env_cfg.get("max_episode_steps") is None else {"max_episode_steps": env_cfg["max_episode_steps"]}
    with quiet_versions():
        env = gym.make(env_cfg["id"], render_mode="rgb_array" if video_folder else None, **limit)
    if video_folder is None:
        return env
    for driver in ("SDL_VIDEODRIVER", "SDL_AUDIODRIVER"):  # pygame draws off-screen, with no display or sound
        os.environ.setdefault(driver, "dummy")
    try:
        record = {"episode_trigger": lambda k: k < video_episodes, "name_prefix": "eval", "disable_logger": True}
        return gym.wrappers.RecordVideo(env, str(video_folder), **record)
    except gym.error.DependencyNotInstalled as error:
        env.close()
        raise RuntimeError(f"video=true needs the video extra: pip install -e '.[video]' ({error})") from None


def play(network: torch.nn.Module, env: gym.Env, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Greedy episodes: argmax_a Q(s, a) at every step; episode k starts from ``env.reset(seed=seed + k)``."""
    returns, lengths = np.zeros(episodes), np.zeros(episodes)
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            with torch.no_grad():
                action = int(network(torch.as_tensor(obs, dtype=torch.float32)).argmax())
            obs, reward, terminated, truncated, _ = env.step(action)
            returns[k] += float(reward)
            lengths[k] += 1
            done = terminated or truncated
    return returns, lengths


def evaluate(cfg: DictConfig) -> Evaluation:
    """Replay the agent of job run ``cfg.run_id`` and log the evaluation run; nothing is logged if the agent
    cannot be loaded or the episodes cannot be played."""
    if cfg.episodes < 1 or cfg.video_episodes < 0:
        raise ValueError(f"episodes must be >= 1 and video_episodes >= 0, got {cfg.episodes}, {cfg.video_episodes}")
    uri = store_uri(cfg.mlflow)
    probe = MlflowClient(uri)
    job = probe.get_run(cfg.run_id)
    experiment = probe.get_experiment(job.info.experiment_id).name
    network, config = load_agent(probe, cfg.run_id)
    with tempfile.TemporaryDirectory() as tmp:
        videos = Path(tmp) / "videos" if cfg.video else None
        env = make_env(config, videos, cfg.video_episodes)
        try:
            returns, lengths = play(network, env, cfg.episodes, cfg.seed)
        finally:
            env.close()
        tracker = Tracker(uri, experiment)
        tags = base_tags(RunKind.EVALUATION, seed=str(cfg.seed)) | {Tag.PARENT: cfg.run_id}
        params = {"run_id": cfg.run_id, "episodes": str(cfg.episodes), "seed": str(cfg.seed), "video": str(cfg.video)}
        with tracker.ending_open_runs():
            (run_id,) = tracker.open([NewRun(f"eval-{job.info.run_name}", tags, params)])
            evaluation = Evaluation(run_id, returns, lengths)
            now = now_ms()
            curves = [
                Metric(name, float(value), now, k)
                for name, values in (("eval_return", returns), ("eval_length", lengths))
                for k, value in enumerate(values, start=1)
            ]
            recorded = videos is not None and videos.is_dir() and any(videos.iterdir())
            artifacts = {"videos": lambda path: shutil.copytree(videos, path)} if recorded else {}
            tracker.finish({run_id: Record(metrics=curves + summary_metrics(evaluation.summary), artifacts=artifacts)})
    log.info("evaluation run %s of job run %s; see it in %s", run_id, cfg.run_id, ui_link(uri, job.info.experiment_id))
    return evaluation


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="evaluate")
def app(cfg: DictConfig) -> None:
    evaluation = evaluate(cfg)
    print(" ".join(f"{k}={v:.4f}" for k, v in evaluation.summary.items()))


def main() -> None:
    """The command: Hydra's app, an expected failure as one message (``src.cli``)."""
    run_command(app)


if __name__ == "__main__":
    main()
