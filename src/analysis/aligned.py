"""A curve table (``src.sources``) as the report's job table: every run's curve on one grid, the runs whose curve
is missing or too short listed and left out, and the return bounds.

Two ways to align, the key ``axis``:

- ``episodes``: a run's i-th logged point is its i-th point (for per-episode returns, its i-th episode); every
  curve is cut to the shortest kept run's number of points.
- ``steps``: the logged step is the x axis (for SB3's Monitor and TensorBoard files, environment steps; SB3
  trains by timesteps, so seeds finish different numbers of episodes). The curves are read on a common grid of
  ``points`` steps, evenly spaced from the latest first step to the earliest last step of the kept runs; a run's
  value at a grid step is its latest value logged at or before it (for per-episode returns, the return of the
  last episode finished by then). ``points`` defaults to the fewest points a kept run has in that range.

A run is too short when it has fewer than 2 points, or fewer points (``episodes``), or a last step (``steps``),
than ``min_fraction`` times the median run's. The metrics' eqs. 5 and 8 then count grid points, not episodes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from src.analysis import metrics
from src.analysis.figures import EPISODES, CurveAxis
from src.analysis.replication import Reliability
from src.analysis.report_files import write_outputs
from src.analysis.tables import SKIPPED_COLUMNS, analyze
from src.analysis.verdicts import MARGINS
from src.config.check import env_presets
from src.engine.envs import return_bounds
from src.sources.curves import Curves, SourceError

AXES = ("episodes", "steps")
MIN_FRACTION = 0.5  # a run shorter than this x the median run is left out, unless the key min_fraction says else


@dataclass(frozen=True)
class Aligned:
    """The kept runs' curves, of equal length, and the runs left out."""

    jobs: pd.DataFrame  # run_id, setup, seed, params, returns, source_path
    skipped: pd.DataFrame  # run, setup, seed, points, last_step, reason, and the curves' settings
    note: str  # what was done, for the report
    x: CurveAxis = EPISODES  # where the curves' points lie: episodes, or the common grid of steps


def _points(curves: Curves, axis: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """run -> (steps, returns) of its finite points in step order; a repeated step cannot be placed on an axis."""
    found = {}
    for run, frame in curves.table.groupby("run", sort=False):
        frame = frame[np.isfinite(frame["return"]) & np.isfinite(frame["step"])].sort_values("step", kind="stable")
        steps = frame["step"].to_numpy()
        if axis == "steps" and len(steps) and (np.diff(steps) == 0).any():
            repeated = steps[1:][np.diff(steps) == 0][0]
            raise SourceError(
                f"curves not aligned: run {run} logs step {repeated:g} more than once, so its points have no order "
                "on axis steps (use axis episodes, or one point per step)"
            )
        found[str(run)] = (steps, frame["return"].to_numpy())
    return found


def align(curves: Curves, axis: str = "episodes", points: int | None = None, min_fraction: float = 0.5) -> Aligned:
    """The job table of ``curves``, aligned on ``axis`` (see the module's docstring)."""
    if axis not in AXES:
        raise SourceError(f"unknown axis {axis!r}: one of {', '.join(AXES)}")
    if points is not None and points < 2:
        raise SourceError(f"points must be at least 2, got {points}")
    found = _points(curves, axis)
    if not any(len(s) for s, _ in found.values()):
        raise SourceError(f"empty curves: none of the {len(found)} runs has a point of {curves.metric!r}")
    size = {run: (len(s), s[-1] if len(s) else np.nan) for run, (s, _) in found.items()}
    length = {run: n if axis == "episodes" else last for run, (n, last) in size.items()}
    median = float(np.nanmedian([v for run, v in length.items() if size[run][0]]))
    reasons = {}
    for run, (n, last) in size.items():
        if n == 0:
            reasons[run] = f"no point of {curves.metric}"
        elif n < 2 or length[run] < min_fraction * median:
            what = f"{n} points" if axis == "episodes" else f"{n} points, the last at step {last:g}"
            reasons[run] = f"too short: {what}, under {min_fraction:g} x the median run's {median:g}"
    kept = [run for run in found if run not in reasons]
    if not kept:
        raise SourceError(f"empty curves: every run is missing or too short ({next(iter(reasons.values()))})")
    if axis == "episodes":
        n = min(size[run][0] for run in kept)
        curve = {run: found[run][1][:n] for run in kept}
        x = EPISODES
        counts = sorted({size[run][0] for run in kept})
        note = (
            f"Curves: {curves.metric}, each run's first {n} points in step order (runs have {counts[0]} to "
            f"{counts[-1]} points; axis episodes).{_cut({run: size[run][0] for run in kept}, 'points')}"
        )
    else:
        start, end = max(found[r][0][0] for r in kept), min(found[r][0][-1] for r in kept)
        if not start < end:
            raise SourceError(
                f"curves not aligned: the kept runs' steps do not overlap (latest first step {start:g}, earliest "
                f"last step {end:g})"
            )
        inside = min(int(((found[r][0] >= start) & (found[r][0] <= end)).sum()) for r in kept)
        n = points or max(inside, 2)
        grid = np.linspace(start, end, n)
        curve = {r: found[r][1][np.searchsorted(found[r][0], grid, side="right") - 1] for r in kept}
        x = CurveAxis(curves.step, grid)
        note = (
            f"Curves: {curves.metric} on a common grid of {n} points of {curves.step}, evenly spaced from {start:g} "
            f"(the latest first step of the kept runs) to {end:g} (the earliest last step); a run's value at a grid "
            "step is its latest value logged at or before it (axis steps). Eqs. 5 and 8 count grid points."
            + _cut({run: found[run][0][-1] for run in kept}, f"{curves.step} logged")
        )
    first = curves.table.drop_duplicates("run").set_index("run")
    settings = curves.settings
    jobs = pd.DataFrame(
        {
            "run_id": kept,
            "setup": first.loc[kept, "setup"].to_numpy(),
            "seed": first.loc[kept, "seed"].astype(int).to_numpy(),
            "params": [{k: first.at[run, k] for k in settings} for run in kept],
            "returns": [curve[run] for run in kept],
            "source_path": first.loc[kept, "source_path"].to_numpy(),
        }
    )
    skipped = pd.DataFrame(
        [
            {
                "run": run,
                "setup": first.at[run, "setup"],
                "seed": int(first.at[run, "seed"]),
                "points": size[run][0],
                "last_step": size[run][1],
                "reason": reason,
                **{k: first.at[run, k] for k in settings},
            }
            for run, reason in reasons.items()
        ],
        columns=[*SKIPPED_COLUMNS, *settings],
    )
    return Aligned(jobs, skipped, note, x)


def _cut(lengths: dict[str, float], unit: str) -> str:
    """Where the kept runs' lengths differ (different budgets), which run sets the common length and how much of
    the others is cut: " Runs differ in length: ..."; else ""."""
    shortest, longest = min(lengths.values()), max(lengths.values())
    if shortest == longest:
        return ""
    ends = [run for run, length in lengths.items() if length == shortest]
    cut = sum(length > shortest for length in lengths.values())
    return (
        f" Runs differ in length ({shortest:g} to {longest:g} {unit}): the common length is set by "
        f"{', '.join(ends[:3])}{' and others' if len(ends) > 3 else ''}, so {cut} of the {len(lengths)} kept runs "
        f"are cut, the longest by {1 - shortest / longest:.0%} of its {longest:g}."
    )


def left_out_by_level(curves: Curves, skipped: pd.DataFrame) -> list[str]:
    """Each setting whose levels lose runs unevenly to ``skipped``: every left-out run is at one level, which loses
    a larger share of its runs than the other levels do. A comparison of that setting then sees that level's
    survivors only (longer runs: the learners, on an episodes axis), which biases it."""
    if not len(skipped):
        return []
    first = curves.table.drop_duplicates("run").set_index("run")
    found = []
    for setting in curves.settings:
        levels = first[setting].astype(str)
        if levels.nunique() < 2:
            continue
        lost = levels.loc[skipped["run"]].value_counts()
        if len(lost) == 1:
            level, count = lost.index[0], int(lost.iloc[0])
            which = "the 1 run left out is" if count == 1 else f"all {count} runs left out are"
            found.append(
                f"{setting}: {which} at {setting}={level} (of its {int((levels == level).sum())} runs), so its "
                "comparisons see that level's longer runs only"
            )
    return found


def _constant(curves: Curves, key: str) -> str | None:
    """The value of a setting that every run shares, else None."""
    if key not in curves.table:
        return None
    values = curves.table[key].unique()
    return str(values[0]) if len(values) == 1 and values[0] != "" else None


def bounds(curves: Curves, r_min: float | None, r_max: float | None, env_id: str | None) -> tuple[float, float, str]:
    """(r_min, r_max, where they come from): the keys r_min and r_max; else the env id's (the key env_id, else the
    runs' setting env.id: this project's env presets, or the env's own reward range); else the runs' settings
    env.r_min and env.r_max (this project's runs)."""
    if (r_min is None) != (r_max is None):
        raise SourceError("give both r_min and r_max, or neither (and an env id)")
    if r_min is not None:
        return float(r_min), float(r_max), "given"
    env = env_id or _constant(curves, "env.id")
    if env is not None and env in env_presets():
        _, low, high = env_presets()[env]
        return low, high, f"the env preset of {env}"
    own = _constant(curves, "env.r_min"), _constant(curves, "env.r_max")
    if None not in own:
        return float(own[0]), float(own[1]), "the runs' env.r_min and env.r_max"
    try:
        found = return_bounds(env) if env is not None else None
    except ValueError as error:  # an env gymnasium does not know
        raise SourceError(f"the return bounds: {error}; give r_min and r_max") from None
    if found is None:
        raise SourceError(
            "the return bounds (eqs. 5 and 8) are unknown"
            + (f": {env} has no preset and defines no reward range" if env else "")
            + ": give r_min and r_max, or env_id"
        )
    return found[0], found[1], f"the reward range of {env}"


def report_curves(
    curves: Curves,
    aligned: Aligned,
    bounds: tuple[float, float, str],
    folder: Path,
    margins: Mapping[str, float] = MARGINS,
) -> tuple[list[Reliability], pd.DataFrame]:
    """The stability report of aligned curves in ``folder`` (``src.analysis.report_files.write_outputs``), saying what
    was read, how it was aligned, the bounds, and which runs were left out and why. Returns the verdicts and the
    setup table."""
    r_min, r_max, where = bounds
    clipped = [metrics.clip_to_bounds(c, r_min, r_max) for c in aligned.jobs["returns"]]
    jobs = aligned.jobs.assign(returns=[c for c, _ in clipped])
    outside = sum(n for _, n in clipped)
    notes = [
        f"Source: {curves.source}, {curves.table['run'].nunique()} runs. {aligned.note} Return bounds "
        f"[{r_min:g}, {r_max:g}] ({where})" + (f"; {outside} points outside them clipped." if outside else ".")
    ]
    if len(aligned.skipped):
        listed = "; ".join(f"{row.run} ({row.reason})" for row in aligned.skipped.head(10).itertuples())
        more = f"; and {len(aligned.skipped) - 10} more" if len(aligned.skipped) > 10 else ""
        runs = "1 run" if len(aligned.skipped) == 1 else f"{len(aligned.skipped)} runs"
        notes.append(f"{runs} left out, listed in runs.csv (column skipped): {listed}{more}.")
        notes += [f"Biased comparison: {text}." for text in left_out_by_level(curves, aligned.skipped)]
    table = analyze(jobs, r_min, r_max)
    found, _ = write_outputs(table, jobs, folder, r_min, r_max, notes, aligned.skipped, margins=margins, x=aligned.x)
    return found, table
