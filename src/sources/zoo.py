"""RL Baselines3 Zoo log folders as they lie on disk: ``logs/ALGO/ENV_EXPID/``, each a run.

A run folder holds the Monitor file of each of its envs (``0.monitor.csv``, ``1.monitor.csv``, ...), ``ENV/args.yml``
(the command's arguments: ``seed``, ``algo``, ``env``), ``ENV/config.yml`` (the hyperparameters it trained with) and,
where the Zoo evaluated the agent, ``evaluations.npz``. EXPID counts the experiments of one algo and env; it is not
the seed (runs started in parallel take their ids in any order), so the seed comes from ``args.yml``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from src.sources.curves import RunCurve, SourceError

EVAL = "eval"  # source.metric=eval: the mean return of each evaluation (evaluations.npz) at its timestep


class _ZooLoader(yaml.SafeLoader):
    """PyYAML's safe loader, and the two Python tags the Zoo's ``yaml.dump`` writes: an OrderedDict, a tuple."""


def _ordered(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
    (pairs,) = loader.construct_sequence(node, deep=True)
    return dict(pairs)


def _tuple(loader: yaml.SafeLoader, node: yaml.Node) -> tuple:
    return tuple(loader.construct_sequence(node, deep=True))


_ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered)
_ZooLoader.add_constructor("tag:yaml.org,2002:python/tuple", _tuple)


def zoo_yaml(path: Path) -> dict[str, Any]:
    """A Zoo ``args.yml`` or ``config.yml`` as a dict."""
    try:
        found = yaml.load(path.read_text(), Loader=_ZooLoader)  # noqa: S506 (a safe loader with two more tags)
    except yaml.YAMLError as error:
        raise SourceError(f"{path}: not a YAML file the Zoo wrote ({str(error).splitlines()[0]})") from None
    if not isinstance(found, dict):
        raise SourceError(f"{path}: the Zoo writes a mapping here, this holds {type(found).__name__}")
    return found


def zoo_runs(roots: list[str], metric: str) -> list[tuple[RunCurve, dict[str, str]]]:
    """Each Zoo run folder under ``roots`` as (its curve, its hyperparameters): the episodes of all its envs' Monitor
    files merged in time order (SB3's ``load_results``), each at the environment steps done by its end; or with
    ``metric`` ``eval`` its evaluations' mean return at their timesteps. Settings: ``algo`` and ``env.id``."""
    from stable_baselines3.common.monitor import LoadMonitorResultsError, load_results

    found = []
    for root in map(Path, roots):
        for args_file in sorted(root.rglob("args.yml")):
            folder = args_file.parent.parent
            args = zoo_yaml(args_file)
            missing = [k for k in ("seed", "algo", "env") if k not in args]
            if missing:
                raise SourceError(f"{args_file}: no {missing}: not the args.yml the Zoo writes")
            config = args_file.parent / "config.yml"
            hyperparameters = zoo_yaml(config) if config.exists() else {}
            relative = folder.relative_to(root).as_posix() if folder != root else folder.name
            if metric == EVAL:
                evaluations = folder / "evaluations.npz"
                if not evaluations.exists():
                    raise SourceError(f"{folder}: no evaluations.npz (the Zoo writes it with --eval-freq > 0)")
                with np.load(evaluations) as data:
                    steps, returns = data["timesteps"], data["results"].mean(axis=1)
            else:
                try:
                    episodes = load_results(str(folder))
                except (LoadMonitorResultsError, AssertionError, KeyError) as error:
                    raise SourceError(f"{folder}: no Monitor file SB3 can read ({error})") from None
                steps, returns = episodes["l"].cumsum().to_numpy(), episodes["r"].to_numpy()
            settings = {"algo": str(args["algo"]), "env.id": str(args["env"])}
            run = RunCurve(relative, str(args["seed"]), settings, str(folder.resolve()), steps, returns)
            found.append((run, {str(k): str(v) for k, v in hyperparameters.items()}))
    if not found:
        raise SourceError(f"no Zoo run folders (ALGO/ENV_EXPID/ENV/args.yml) under {', '.join(roots)}")
    return found


def varied_within_algo(runs: list[tuple[RunCurve, dict[str, str]]]) -> set[str]:
    """The hyperparameters whose value differs between runs of one algo: the Zoo's own sweeps. The others only
    restate the algo (each algo's tuned values), so they are not settings of their own."""
    values: dict[tuple[str, str], set[str]] = {}
    for run, hyperparameters in runs:
        for key, value in hyperparameters.items():
            values.setdefault((run.settings["algo"], key), set()).add(value)
    return {key for (_, key), seen in values.items() if len(seen) > 1}
