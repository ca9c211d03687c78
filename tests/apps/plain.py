"""A plain Hydra app (no batched path) on the population launcher, and a callback that notes job events."""

from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig


class EventLog(Callback):
    """Appends one line per job event to ``<sweep dir>/events.txt``; with ``runs``, also the state of the job's
    MLflow run (the ddqn app's JobOutcome carries its id; at job start the run is found by the job's overrides)."""

    def __init__(self, runs: bool = False) -> None:
        self.runs = runs

    def _note(self, config: DictConfig, line: str) -> None:
        with open(Path(config.hydra.sweep.dir) / "events.txt", "a") as log:
            log.write(line + "\n")

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        line = f"start {config.hydra.job.num} {HydraConfig.get().job.override_dirname}"
        if self.runs:
            client = MlflowClient()
            (experiment,) = [e for e in client.search_experiments() if e.name == config.mlflow.experiment]
            overrides = " ".join(config.hydra.overrides.task)
            runs = [
                r for r in client.search_runs([experiment.experiment_id]) if r.data.tags.get("overrides") == overrides
            ]
            (run,) = runs
            trained = bool(client.get_metric_history(run.info.run_id, "episode_return"))
            line += f" run={run.info.status} trained={trained}"
        self._note(config, line)

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        line = f"end {config.hydra.job.num} {job_return.status.name}"
        if self.runs:
            client, run_id = MlflowClient(), job_return.return_value.run_id
            episodes = len(client.get_metric_history(run_id, "episode_return"))
            line += f" run={client.get_run(run_id).info.status} episodes={episodes}"
        else:
            line += f" value={job_return.return_value}"
        self._note(config, line)


@hydra.main(version_base="1.3", config_path="conf", config_name="plain")
def main(cfg: DictConfig) -> int:
    with open(Path(HydraConfig.get().sweep.dir) / "events.txt", "a") as log:
        log.write(f"task {HydraConfig.get().job.num}\n")
    return cfg.x * 10


if __name__ == "__main__":
    main()
