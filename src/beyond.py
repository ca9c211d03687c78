"""``python -m src.beyond [key=value ...]``: regenerate docs/beyond.md (``src.documents.beyond_the_paper``).

The keys are ``conf/beyond.yaml``'s: ``extra`` (overrides added to every grid sweep), ``study_extra`` (to each
study), ``trials``, ``random_episodes``, ``out``, ``mlflow.*``.
"""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.cli import run_command
from src.config.location import CONFIG_PATH
from src.documents.beyond_the_paper import generate
from src.documents.common import DOCS
from src.tracking.connection import store_uri


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="beyond")
def app(cfg: DictConfig) -> None:
    out = DOCS if cfg.out is None else Path(cfg.out)
    uri = store_uri(cfg.mlflow)
    generate(uri, cfg.mlflow.experiment, out, list(cfg.extra), list(cfg.study_extra), cfg.trials, cfg.random_episodes)


def main() -> None:
    """The command: Hydra's app, an expected failure as one message (``src.cli``)."""
    run_command(app)


if __name__ == "__main__":
    main()
