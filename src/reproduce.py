"""``python -m src.reproduce [key=value ...]``: regenerate docs/reproduction.md (``src.documents.reproduction``).

The keys are ``conf/reproduce.yaml``'s: ``extra`` (overrides added to every sweep), ``out``, ``mlflow.*``.
"""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.cli import run_command
from src.config.location import CONFIG_PATH
from src.documents.common import DOCS
from src.documents.reproduction import generate
from src.tracking.connection import store_uri


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="reproduce")
def app(cfg: DictConfig) -> None:
    out = DOCS if cfg.out is None else Path(cfg.out)
    generate(store_uri(cfg.mlflow), cfg.mlflow.experiment, out, list(cfg.extra))


def main() -> None:
    """The command: Hydra's app, an expected failure as one message (``src.cli``)."""
    run_command(app)


if __name__ == "__main__":
    main()
