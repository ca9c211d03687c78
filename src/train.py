"""Entry point: ``python -m src.train`` trains Double DQN and tracks it in MLflow."""

from __future__ import annotations

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from src import metrics
from src.config import agent_spec, shared_spec, validate
from src.population import AgentResult, train_population
from src.tracking import flatten, log_result, open_experiment, run_tags, tracked_run, tracking_uri


def summarize(cfg: DictConfig, result: AgentResult) -> dict[str, float]:
    """The run's paper metrics (eqs. 4-6 and Appendix A) and its mean return."""
    bounds = (cfg.env.r_min, cfg.env.r_max)
    returns = result.episode_return
    return {
        "convergence_stability": metrics.convergence_stability(returns, *bounds),
        "learnings": metrics.learnings(returns, *bounds),
        "mean_return": float(returns.mean()),
    }


def overrides_string() -> str:
    return " ".join(HydraConfig.get().overrides.task) if HydraConfig.initialized() else ""


def train(cfg: DictConfig) -> dict[str, float]:
    """Validate, train one agent, log it as one MLflow run; return its summary metrics."""
    validate(cfg)
    torch.set_num_threads(cfg.train.torch_threads)
    client, experiment_id = open_experiment(tracking_uri(cfg.mlflow.tracking_uri), cfg.mlflow.experiment)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    with tracked_run(client, experiment_id, flatten(resolved), run_tags(cfg.seed, overrides_string())) as run_id:
        (result,) = train_population(shared_spec(cfg), [agent_spec(cfg)])
        summary = summarize(cfg, result)
        exploration = "temperature" if cfg.exploration.kind == "boltzmann" else "epsilon"
        log_result(client, run_id, result, exploration, summary, OmegaConf.to_yaml(resolved), cfg.mlflow.log_curve_png)
    return summary


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> dict[str, float]:
    summary = train(cfg)
    print(" ".join(f"{k}={v:.4f}" for k, v in summary.items()))
    return summary


if __name__ == "__main__":
    main()
