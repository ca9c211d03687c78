"""``python -m src.seeds_auto [key=value ...]``: regenerate docs/seeds_auto.md (``src.documents.seeds_auto``).

The keys are ``conf/seeds_auto.yaml``'s: ``orders``, ``seed``, ``extra``, ``out``, ``mlflow.*``.
"""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.cli import run_command
from src.config.location import CONFIG_PATH
from src.documents.common import DOCS
from src.documents.seeds_auto import generate
from src.tracking.connection import store_uri


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="seeds_auto")
def app(cfg: DictConfig) -> None:
    out = DOCS if cfg.out is None else Path(cfg.out)
    generate(store_uri(cfg.mlflow), cfg.mlflow.experiment, out, list(cfg.extra), cfg.orders, cfg.seed)


def main() -> None:
    """The command: Hydra's app, an expected failure as one message (``src.cli``)."""
    run_command(app)


if __name__ == "__main__":
    main()
