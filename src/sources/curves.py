"""The curve table: every logged point of every run's curve, whoever trained the runs.

One row per point, columns ``run`` (a name unique in the table), ``setup`` (a hash of the run's settings), ``seed``,
``step`` (as the source logged it), ``return``, ``source_path`` (where the run came from), then one column per
setting (text, as MLflow params are). A run that logs no point of the metric keeps one row with NaN step and
return, so that the report lists it instead of dropping it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from src.tracking.run_schema import setup_key

CORE = ("run", "setup", "seed", "step", "return", "source_path")
# A folder's last part ends in the seed; the folders above it, if any, name the setup.
DEFAULT_PATTERN = r"(?:(?P<setup>.+)/)?[^/]*?(?P<seed>\d+)$"
# CleanRL's run folders, runs/{env_id}__{exp_name}__{seed}__{unix time}: the seed is the third field, not the last.
CLEANRL_PATTERN = r"(?:(?P<setup>.+)/)?(?P<env__id>[^/]+?)__(?P<exp_name>[^/]+?)__(?P<seed>\d+)__\d+$"


def folder_pattern(relative: str, given: str | None) -> str:
    """The pattern of a run folder: the one given, else CleanRL's for a folder named as CleanRL names its runs,
    else ``DEFAULT_PATTERN``."""
    if given:
        return given
    return CLEANRL_PATTERN if re.search(CLEANRL_PATTERN, relative) else DEFAULT_PATTERN


class SourceError(ValueError):
    """Input that cannot become a curve table; the message says what is wrong and what to give instead."""


@dataclass(frozen=True)
class RunCurve:
    """One run as a source reads it."""

    run: str
    seed: str
    settings: Mapping[str, str]
    source_path: str
    steps: ArrayLike
    returns: ArrayLike


@dataclass(frozen=True)
class Curves:
    """A curve table and what its columns mean."""

    table: pd.DataFrame
    source: str  # mlflow, monitor, tensorboard, table
    metric: str  # what the returns are: episode_return, rollout/ep_rew_mean, ...
    step: str  # what a logged step counts, in words ("environment steps", "the logged step")
    axis: str = "episodes"  # the x axis the source's runs share: steps where they train for a number of steps

    @property
    def settings(self) -> list[str]:
        return [c for c in self.table.columns if c not in CORE]

    def naming(self, values: Mapping[str, object], seed: object = None) -> dict[str, object]:
        """A run's or a setup's settings (``values``) and ``seed`` in the order it is named by them: the settings
        that differ between runs, the seed, then the rest, so that names MLflow's UI cuts short
        (``lr=0.001-s2-id=CartPole-v1``) still tell runs apart."""
        runs = self.table.drop_duplicates("run")
        varied = [k for k in self.settings if runs[k].nunique() > 1]
        named = {k: values[k] for k in varied} | ({} if seed is None else {"seed": seed})
        return named | {k: values[k] for k in self.settings if k not in varied}


def curve_table(runs: Sequence[RunCurve], where: str) -> pd.DataFrame:
    """The curve table of ``runs`` (read from ``where``, for the messages); every run has the same settings."""
    if not runs:
        raise SourceError(f"{where}: no runs found")
    names = pd.Series([r.run for r in runs])
    if names.duplicated().any():
        raise SourceError(f"{where}: runs named more than once: {sorted(set(names[names.duplicated()]))[:5]}")
    bad = [(r.run, r.seed) for r in runs if not re.fullmatch(r"-?\d+", str(r.seed).strip())]
    if bad:
        raise SourceError(f"{where}: a seed must be a whole number; (run, seed): {bad[:5]}")
    keys = sorted({k for r in runs for k in r.settings})
    frames = []
    for r in runs:
        steps, returns = np.asarray(r.steps, dtype=np.float64), np.asarray(r.returns, dtype=np.float64)
        if len(steps) != len(returns):
            raise SourceError(f"{where}: run {r.run} has {len(steps)} steps but {len(returns)} returns")
        if not len(steps):
            steps, returns = np.array([np.nan]), np.array([np.nan])
        settings = {k: str(r.settings.get(k, "")) for k in keys}
        frames.append(
            pd.DataFrame(
                {
                    "run": r.run,
                    "setup": setup_key(settings),
                    "seed": int(str(r.seed).strip()),
                    "step": steps,
                    "return": returns,
                    "source_path": r.source_path,
                    **settings,
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def match_folder(relative: str, pattern: str, seed: str) -> tuple[str, dict[str, str]]:
    """(seed, settings) of a run folder from a regex's named groups, searched in its path (``/``-separated,
    relative to the root given): group ``seed`` (or the one named by ``seed``) is the seed, every other group a
    setting; ``__`` in a group's name stands for a dot (``agent__lr`` is ``agent.lr``)."""
    found = re.search(pattern, relative)
    if found is None:
        raise SourceError(f"run folder {relative!r} does not match the pattern {pattern!r}: give one that does")
    groups = {k.replace("__", "."): v for k, v in found.groupdict().items() if v is not None}
    if seed not in groups:
        raise SourceError(f"the pattern {pattern!r} has no group (?P<{seed}>...) naming the seed")
    value = groups.pop(seed)
    return value, groups
