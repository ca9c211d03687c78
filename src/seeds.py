"""``python -m src.seeds [key=value ...]``: regenerate docs/seeds.md (``src.documents.seeds_needed``).

The keys are ``conf/seeds.yaml``'s: ``seeds``, ``set_size``, ``sweeps``, ``auto``, ``study``, ``extra`` (overrides
added to every sweep), ``out``, ``mlflow.*``.
"""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from src.cli import run_command
from src.config.location import CONFIG_PATH
from src.documents.common import DOCS
from src.documents.seeds_needed import generate
from src.tracking.connection import store_uri


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="seeds")
def app(cfg: DictConfig) -> None:
    out = DOCS if cfg.out is None else Path(cfg.out)
    uri = store_uri(cfg.mlflow)
    generate(
        uri, cfg.mlflow.experiment, out, list(cfg.extra), cfg.seeds, cfg.set_size, list(cfg.sweeps), cfg.study, cfg.auto
    )


def main() -> None:
    """The command: Hydra's app, an expected failure as one message (``src.cli``)."""
    run_command(app)


if __name__ == "__main__":
    main()
