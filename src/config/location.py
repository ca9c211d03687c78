"""Where Hydra finds the app's configs: the checkout's top-level ``conf/``, else the copy a wheel carries.

A wheel maps ``conf/`` into the package ``src.conf`` when it is built (``pyproject.toml``'s package-dir), so an
installed command reads ``pkg://src.conf``; a checkout, or an editable install (a .pth to the project root),
reads ``conf/`` itself: one copy of the configs.
"""

from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

CHECKOUT_CONF = Path(__file__).resolve().parents[2] / "conf"
IN_CHECKOUT = (CHECKOUT_CONF / "train.yaml").is_file()
# the config_path of every @hydra.main entry point
CONFIG_PATH = str(CHECKOUT_CONF) if IN_CHECKOUT else "pkg://src.conf"


def config_dir() -> Traversable:
    """The folder of the app's configs, in a checkout or in an installed wheel."""
    return CHECKOUT_CONF if IN_CHECKOUT else files("src.conf")
