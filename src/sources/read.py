"""The readers: each source's runs as a curve table (``src.sources.curves``).

- ``mlflow``: runs of an MLflow experiment (or a list of run ids): the metric's points with their logged steps,
  the seed from a param or tag, the setup from the other params.
- ``monitor``: SB3 ``Monitor`` folders (``*monitor.csv``, read with SB3's own ``load_results``): one run per folder,
  each episode a point at the environment steps done by its end.
- ``tensorboard``: TensorBoard event files, one run per folder, the points of one scalar tag (``tbparse``).
- ``table``: a CSV or parquet table with columns run, seed, setting..., step, return.
- ``zoo``: RL Baselines3 Zoo log folders (``logs/ALGO/ENV_EXPID/``, ``src.sources.zoo``): the seed, algo and env
  from each run's ``args.yml``, the hyperparameters its algo's runs vary from its ``config.yml``.

Folder sources take the seed and the settings from the folder's path (``match_folder``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import pandas as pd
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from src.sources.curves import Curves, RunCurve, SourceError, curve_table, folder_pattern, match_folder
from src.sources.zoo import EVAL, varied_within_algo, zoo_runs
from src.tracking.connection import search_all
from src.tracking.run_schema import RunKind, Tag
from src.tracking.sqlstore import metric_points

SOURCES = ("mlflow", "monitor", "tensorboard", "table", "zoo")
AGGREGATES = {str(k) for k in (RunKind.SWEEP, RunKind.SETUP, RunKind.TRIAL, RunKind.EVALUATION, RunKind.REPORT)}
TENSORBOARD_METRICS = ("rollout/ep_rew_mean", "charts/episodic_return")  # SB3's logger, CleanRL's


@dataclass
class SourceSpec:
    """Which runs to read and how (the report's keys; defaults in brackets)."""

    source: str
    path: Sequence[str] = ()  # files or folders (monitor, tensorboard, table)
    experiment: str | None = None  # mlflow: the experiment to read
    runs: Sequence[str] = ()  # mlflow: run ids (default: every finished run of the experiment)
    filter: str = ""  # mlflow: an MLflow search filter, e.g. "params.algo = 'dqn'"
    metric: str | None = None  # the curve (episode_return; tensorboard: rollout/ep_rew_mean; table: return)
    seed: str = "seed"  # the param, tag, column or pattern group that names the seed
    setup: Sequence[str] = field(default_factory=tuple)  # the params that define a setup (default: all but the seed)
    pattern: str | None = None  # folder sources: a regex with named groups on each run folder's path (None:
    # CleanRL's fields for folders CleanRL names, else DEFAULT_PATTERN: the trailing number is the seed)
    run_column: str = "run"  # table: the columns of the run's name and its steps
    step_column: str = "step"


def read(spec: SourceSpec, client: MlflowClient | None = None) -> Curves:
    """The curve table of the runs ``spec`` names."""
    if spec.source not in SOURCES:
        raise SourceError(f"unknown source {spec.source!r}: one of {', '.join(SOURCES)}")
    if spec.source == "mlflow":
        if client is None or spec.experiment is None and not spec.runs:
            raise SourceError("source mlflow: give the experiment to read (and a tracking URI), or run ids")
        return mlflow_runs(client, spec)
    if not spec.path:
        raise SourceError(f"source {spec.source}: give the path of its files")
    missing = [p for p in spec.path if not Path(p).exists()]
    if missing:
        raise SourceError(f"source {spec.source}: no such file or folder: {missing}")
    readers = {"monitor": monitor_folders, "tensorboard": tensorboard_files, "table": table_file, "zoo": zoo_logs}
    return readers[spec.source](spec)


def _selected(spec: SourceSpec, settings: dict[str, str], where: str) -> dict[str, str]:
    """The settings that define a setup: those ``spec.setup`` names (each must be there), else all of them."""
    if not spec.setup:
        return settings
    missing = [k for k in spec.setup if k not in settings]
    if missing:
        raise SourceError(f"{where}: no setting {missing} (it has {sorted(settings)})")
    return {k: settings[k] for k in spec.setup}


def mlflow_runs(client: MlflowClient, spec: SourceSpec) -> Curves:
    """Finished runs of the experiment (or the given run ids), without this project's aggregate runs (sweeps,
    setups, trials, evaluations); the seed from the param or tag ``spec.seed``."""
    metric = spec.metric or "episode_return"
    if spec.runs:
        try:
            found = [client.get_run(run_id) for run_id in spec.runs]
        except MlflowException as error:
            raise SourceError(f"source mlflow: {error.message}") from None
        where = f"runs {', '.join(spec.runs)}"
    else:
        experiment = client.get_experiment_by_name(spec.experiment)
        if experiment is None:
            raise SourceError(f"no experiment named {spec.experiment!r} in this tracking store")
        clauses = ["attributes.status = 'FINISHED'", *([spec.filter] if spec.filter else [])]
        found = search_all(client, experiment.experiment_id, " and ".join(clauses))
        where = f"experiment {spec.experiment}"
    found = [r for r in found if r.data.tags.get(Tag.KIND) not in AGGREGATES]
    no_seed = [r.info.run_id for r in found if spec.seed not in r.data.params and spec.seed not in r.data.tags]
    if no_seed:
        raise SourceError(
            f"{where}: runs {no_seed[:5]} have no param or tag {spec.seed!r} naming the seed: "
            "say which one does (the seed key)"
        )
    if found and not any(metric in r.data.metrics for r in found):
        logged = sorted({k for r in found for k in r.data.metrics})
        raise SourceError(f"{where}: no run logs the metric {metric!r}; they log {logged[:20]}")
    points = metric_points(client, [r.info.run_id for r in found], metric)
    runs = []
    for r in found:
        params = {k: v for k, v in r.data.params.items() if k != spec.seed and not k.startswith("mlflow.")}
        steps, values = points[r.info.run_id]
        seed = r.data.params.get(spec.seed, r.data.tags.get(spec.seed))
        runs.append(RunCurve(r.info.run_id, seed, _selected(spec, params, r.info.run_id), r.info.run_id, steps, values))
    return Curves(curve_table(runs, where), "mlflow", metric, "the logged step")


def _folders(spec: SourceSpec, marker: str) -> list[tuple[Path, str]]:
    """(folder, its path for the pattern) of every run folder under the given roots: folders holding a file
    whose name matches ``marker``; a root that is itself a run folder is matched by its own name."""
    found = []
    for root in map(Path, spec.path):
        folders = sorted({f.parent for f in root.rglob(marker)})
        found += [(f, (f.relative_to(root) if f != root else Path(root.resolve().name)).as_posix()) for f in folders]
    if not found:
        raise SourceError(f"no files {marker} under {', '.join(spec.path)}")
    return found


def monitor_folders(spec: SourceSpec) -> Curves:
    """SB3 Monitor folders: per episode its return ``r`` at the environment steps done by its end (the sum of
    the lengths ``l``; several Monitor files in one folder, a vectorised env's, are merged in time order by
    SB3's ``load_results``). The env id in a Monitor file's header becomes the setting ``env.id``."""
    from stable_baselines3.common.monitor import LoadMonitorResultsError, get_monitor_files, load_results

    runs = []
    for folder, relative in _folders(spec, "*monitor.csv"):
        try:
            episodes = load_results(str(folder))
            headers = [
                json.loads(Path(f).read_text().split("\n", 1)[0].lstrip("#")) for f in get_monitor_files(str(folder))
            ]
        except (LoadMonitorResultsError, AssertionError, json.JSONDecodeError, KeyError) as error:
            raise SourceError(f"{folder}: not a Monitor file SB3 can read ({error or 'no # header line'})") from None
        seed, settings = match_folder(relative, folder_pattern(relative, spec.pattern), spec.seed)
        env_ids = {h.get("env_id") for h in headers} - {None}
        settings |= {"env.id": env_ids.pop()} if len(env_ids) == 1 else {}
        steps = episodes["l"].cumsum().to_numpy()
        runs.append(
            RunCurve(relative, seed, _selected(spec, settings, relative), str(folder.resolve()), steps, episodes["r"])
        )
    return Curves(curve_table(runs, ", ".join(spec.path)), "monitor", "episode_return", "environment steps", "steps")


def tensorboard_files(spec: SourceSpec) -> Curves:
    """TensorBoard event files (``tbparse``): one run per folder of event files, the points of the scalar tag
    ``spec.metric`` at their global steps (for SB3 and CleanRL, environment steps). Without ``spec.metric``: SB3's
    ``rollout/ep_rew_mean`` where the files log it, else CleanRL's ``charts/episodic_return``."""
    from tbparse import SummaryReader

    folders = _folders(spec, "events.out.tfevents.*")
    scalars = {}
    for folder, relative in folders:
        found = SummaryReader(str(folder), event_types={"scalars"}).scalars
        scalars[relative] = pd.DataFrame(columns=["step", "tag", "value"]) if found.empty else found
    tags = set().union(*(set(s["tag"]) for s in scalars.values()))
    metric = spec.metric or next((t for t in TENSORBOARD_METRICS if t in tags), TENSORBOARD_METRICS[0])
    if metric not in tags:
        raise SourceError(
            f"{', '.join(spec.path)}: no event file logs the tag {metric!r}; they log {sorted(tags)[:20]}"
        )
    runs = []
    for folder, relative in folders:
        points = scalars[relative][scalars[relative]["tag"] == metric].sort_values("step")
        seed, settings = match_folder(relative, folder_pattern(relative, spec.pattern), spec.seed)
        selected = _selected(spec, settings, relative)
        runs.append(RunCurve(relative, seed, selected, str(folder.resolve()), points["step"], points["value"]))
    return Curves(curve_table(runs, ", ".join(spec.path)), "tensorboard", metric, "the logged step", "steps")


def zoo_logs(spec: SourceSpec) -> Curves:
    """RL Baselines3 Zoo log folders (``src.sources.zoo``): per run, its Monitor files' episodes at environment
    steps (``spec.metric`` ``eval``: its evaluations' mean return at their timesteps); settings ``algo``, ``env.id``
    and the hyperparameters that its algo's runs vary."""
    metric = spec.metric or "episode_return"
    found = zoo_runs(list(spec.path), EVAL if metric == EVAL else "episode_return")
    varied = varied_within_algo(found)
    runs = [
        replace(run, settings=_selected(spec, run.settings | {k: v for k, v in hp.items() if k in varied}, run.run))
        for run, hp in found
    ]
    what = "timesteps of the evaluations" if metric == EVAL else "environment steps"
    return Curves(curve_table(runs, ", ".join(spec.path)), "zoo", metric, what, "steps")


def table_file(spec: SourceSpec) -> Curves:
    """A CSV or parquet table, one row per point: the run's name, its seed, its settings (the other columns, or
    those ``spec.setup`` names), the step and the return (column ``spec.metric``, default ``return``)."""
    metric = spec.metric or "return"
    frames = []
    for path in spec.path:
        suffix = Path(path).suffix.lower()
        if suffix not in (".csv", ".parquet", ".pq"):
            raise SourceError(f"{path}: a table is a .csv or .parquet file")
        frames.append((path, pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)))
    runs = []
    for path, frame in frames:
        needed = [spec.run_column, spec.seed, spec.step_column, metric]
        missing = [c for c in needed if c not in frame.columns]
        if missing:
            raise SourceError(
                f"{path}: no column {missing} (it has {list(frame.columns)}); the run, seed, step and return columns "
                "are named by the keys run_column, seed, step_column and metric"
            )
        others = [c for c in frame.columns if c not in needed]
        for run, points in frame.groupby(spec.run_column, sort=False):
            settings = {c: str(points[c].iloc[0]) for c in others}
            where = f"{Path(path).resolve()}#{run}"
            seeds = points[spec.seed].unique()
            if len(seeds) != 1:
                raise SourceError(f"{where}: a run has one seed, this one {list(seeds)[:5]}")
            points = points.sort_values(spec.step_column)
            curve = RunCurve(
                str(run), seeds[0], _selected(spec, settings, where), where, points[spec.step_column], points[metric]
            )
            runs.append(curve)
    return Curves(curve_table(runs, ", ".join(spec.path)), "table", metric, f"the column {spec.step_column}")
