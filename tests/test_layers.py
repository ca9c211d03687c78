"""The layers as a contract: import-linter's contracts in pyproject.toml hold (CONTRIBUTING.md, "The layers")."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _lint(folder: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` (import-linter's command) on the tree and pyproject.toml in ``folder``."""
    command = [shutil.which("lint-imports") or "lint-imports", "--config", str(folder / "pyproject.toml")]
    env = {**os.environ, "PYTHONPATH": str(folder)}
    return subprocess.run(command, cwd=folder, capture_output=True, text=True, timeout=120, env=env)


def test_the_layers_hold():
    out = _lint(ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "4 kept, 0 broken" in out.stdout


def test_a_lower_layer_importing_a_higher_one_breaks_the_contract(tmp_path):
    """The contract can fail: the same layers over a copy of the tree in which the engine imports the analysis."""
    for package in ("src", "hydra_plugins"):
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__", "conf"))
    (tmp_path / "src" / "engine" / "rng.py").write_text(
        (ROOT / "src" / "engine" / "rng.py").read_text() + "\nimport src.analysis.metrics  # noqa\n"
    )
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    out = _lint(tmp_path)
    assert out.returncode != 0 and "src.engine.rng -> src.analysis.metrics" in out.stdout, out.stdout + out.stderr
