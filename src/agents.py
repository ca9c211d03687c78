"""Saved agents: a job's final online network in its MLflow run, in MLflow's state_dict format.

The run's ``agent/`` artifact is ``mlflow.pytorch.save_state_dict`` of the network module's state_dict,
whichever engine trained it (the native kernels' weights map onto ``networks.MLP``). The run's
``config.yaml`` says which module and env: ``load_agent`` builds the module and loads the weights.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mlflow.pytorch
import numpy as np
import torch
import yaml
from mlflow import MlflowClient
from numpy.typing import NDArray

from src.config import network_spec
from src.engine.envs import check_env
from src.engine.networks import build_network

AGENT_ARTIFACT = "agent"


def save_agent(weights: dict[str, NDArray[np.float32]], folder: Path) -> None:
    """Write ``weights`` (a state_dict of numpy arrays) to ``folder`` as MLflow's state_dict format does."""
    mlflow.pytorch.save_state_dict({name: torch.from_numpy(np.array(w)) for name, w in weights.items()}, str(folder))


def run_config(client: MlflowClient, run_id: str) -> dict[str, Any]:
    """The resolved config a job run was trained with (its ``config.yaml`` artifact)."""
    path = client.download_artifacts(run_id, "config.yaml")
    return yaml.safe_load(Path(path).read_text())


def load_agent(client: MlflowClient, run_id: str) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The run's saved network, built as its config says and in eval mode, and that config."""
    config = run_config(client, run_id)
    artifacts = {a.path for a in client.list_artifacts(run_id)}
    if AGENT_ARTIFACT not in artifacts:
        raise FileNotFoundError(
            f"run {run_id} has no saved agent (artifact {AGENT_ARTIFACT!r}); it was trained with "
            "mlflow.log_agent=false: train it again with mlflow.log_agent=true"
        )
    obs_size, n_actions = check_env(config["env"]["id"])
    network = build_network(network_spec(config), obs_size, n_actions)
    folder = client.download_artifacts(run_id, AGENT_ARTIFACT)
    network.load_state_dict(mlflow.pytorch.load_state_dict(folder))
    return network.eval(), config
