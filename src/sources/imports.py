"""Runs another tool trained, written to MLflow as the report (source ``mlflow``) and MLflow's UI read them.

Each run of a curve table becomes one FINISHED run of kind ``imported``: its settings and seed as params, its
curve as the metric the source names (each point at its logged step), and the tags ``source`` and
``source_path`` (the run's files). A run whose source path the experiment already holds is not written again.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from mlflow.entities import Metric

from src.sources.curves import Curves, SourceError
from src.tracking.connection import search_all
from src.tracking.provenance import base_tags
from src.tracking.run_schema import RunKind, Tag, run_name, runs_filter
from src.tracking.runs import Record, Tracker, now_ms
from src.tracking.sqlstore import NewRun


def import_runs(tracker: Tracker, curves: Curves, parents: Mapping[str, str] | None = None) -> tuple[list[str], int]:
    """Write the runs of ``curves`` that the tracker's experiment does not hold yet, each a child of its setup's
    run in ``parents`` (setup key -> run id) where given: (the new run ids, how many it held already)."""
    parents = parents or {}
    table = curves.table
    points = table[np.isfinite(table["step"])]
    if len(points) and not np.array_equal(points["step"], np.round(points["step"])):
        raise SourceError(f"{curves.source}: MLflow steps are whole numbers, these runs log fractional steps")
    held = {
        r.data.tags.get(Tag.SOURCE_PATH)
        for r in search_all(tracker.client, tracker.experiment_id, runs_filter(RunKind.IMPORTED))
    }
    runs = table.drop_duplicates("run")
    new = runs[~runs["source_path"].isin(held)]
    settings = curves.settings
    opened = tracker.open(
        [
            NewRun(
                run_name(curves.naming(run, run["seed"]))[:250],
                base_tags(
                    RunKind.IMPORTED,
                    seed=str(run["seed"]),
                    setup=run["setup"],
                    source=curves.source,
                    source_path=run["source_path"],
                )
                | ({Tag.PARENT: parents[run["setup"]]} if run["setup"] in parents else {}),
                {k: str(run[k]) for k in settings} | {"seed": str(run["seed"])},
            )
            for _, run in new.iterrows()
        ]
    )
    now = now_ms()
    by_run = dict(tuple(points.groupby("run", sort=False)))
    records = {}
    for run_id, run in zip(opened, new["run"], strict=True):
        logged = by_run.get(run)
        values = [] if logged is None else zip(logged["step"].astype(np.int64), logged["return"], strict=True)
        records[run_id] = Record(metrics=[Metric(curves.metric, float(v), now, int(s)) for s, v in values])
    tracker.finish(records)
    return opened, len(runs) - len(new)
