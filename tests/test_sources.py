"""Runs this project did not train: the sources' curve tables, their alignment, the importer, bad input, the
comparisons of any factor; and (slow) the report on real Stable-Baselines3 output."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from src import report as report_command
from src.analysis import metrics
from src.analysis.aligned import align, bounds
from src.analysis.figures import CurveAxis, learning_curves
from src.sources.curves import Curves, RunCurve, SourceError, curve_table, match_folder
from src.sources.imports import import_runs
from src.sources.read import SourceSpec, read
from src.tracking.run_schema import RunKind, Tag, runs_filter
from src.tracking.runs import Tracker


def _curves(runs: dict[str, tuple[list, list]], seeds: dict[str, int] | None = None) -> Curves:
    """A curve table of runs {name: (steps, returns)}, one setup, seeds in order unless given."""
    seeds = seeds or {name: k for k, name in enumerate(runs)}
    table = curve_table([RunCurve(n, str(seeds[n]), {}, n, s, r) for n, (s, r) in runs.items()], "test")
    return Curves(table, "table", "return", "the column step")


def test_align_on_episodes_cuts_to_the_shortest_kept_run_and_lists_the_short_one():
    aligned = align(_curves({"a": ([10, 20, 30, 40], [1, 2, 3, 4]), "b": ([15, 25, 35], [5, 6, 7]), "c": ([1], [9])}))
    assert [list(c) for c in aligned.jobs["returns"]] == [[1, 2, 3], [5, 6, 7]]
    assert list(aligned.skipped["run"]) == ["c"] and "too short: 1 points" in aligned.skipped["reason"].iloc[0]


def test_align_on_steps_reads_each_run_on_a_common_grid():
    runs = {"a": ([10, 20, 30, 40], [1, 2, 3, 4]), "b": ([15, 25, 35], [5, 6, 7])}
    # grid from 15 (the latest first step) to 35 (the earliest last step); a's latest value at or before each step
    aligned = align(_curves(runs), "steps")
    assert [list(c) for c in aligned.jobs["returns"]] == [[1, 3], [5, 7]]  # 2 points: a has 2 in [15, 35]
    aligned = align(_curves(runs), "steps", points=3)
    assert [list(c) for c in aligned.jobs["returns"]] == [[1, 2, 3], [5, 6, 7]]
    assert "common grid of 3 points" in aligned.note
    assert list(aligned.x.steps) == [15, 25, 35] and aligned.x.label == _curves(runs).step
    assert align(_curves(runs)).x.steps is None  # episodes


def test_the_learning_curves_lie_on_the_axis_the_curves_were_aligned_on(tmp_path, monkeypatch):
    import matplotlib.axes

    drawn = []
    monkeypatch.setattr(matplotlib.axes.Axes, "plot", lambda ax, x, y, **kw: drawn.append(list(x)))
    monkeypatch.setattr(matplotlib.axes.Axes, "set", lambda ax, **kw: drawn.append(kw["xlabel"]))
    curves = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    learning_curves(curves, [0, 1], tmp_path / "a.png", CurveAxis("environment steps", np.array([15.0, 25.0, 35.0])))
    learning_curves(curves, [0, 1], tmp_path / "b.png")
    assert drawn == [[15.0, 25.0, 35.0]] * 2 + ["environment steps"] + [[1, 2, 3]] * 2 + ["episode"]


def test_a_run_without_the_metric_is_listed_and_skipped():
    aligned = align(_curves({"a": ([1, 2, 3], [1, 2, 3]), "b": ([1, 2, 3], [3, 2, 1]), "none": ([], [])}))
    assert list(aligned.jobs["run_id"]) == ["a", "b"]
    assert aligned.skipped.set_index("run").at["none", "reason"] == "no point of return"


@pytest.mark.parametrize(
    ("runs", "axis", "message"),
    [
        ({"a": ([], []), "b": ([], [])}, "episodes", "empty curves: none of the 2 runs"),
        ({"a": ([1, 2], [1, 2]), "b": ([5, 6], [1, 2])}, "steps", "curves not aligned: the kept runs' steps do not"),
        ({"a": ([1, 1, 2], [1, 2, 3]), "b": ([1, 2], [1, 2])}, "steps", "logs step 1 more than once"),
        ({"a": ([1, 2], [1, 2])}, "time", "unknown axis 'time'"),
    ],
)
def test_bad_curves_get_a_clear_error(runs, axis, message):
    with pytest.raises(SourceError, match=message):
        align(_curves(runs), axis)


def test_folder_pattern_names_seed_and_settings():
    assert match_folder("lr=0.001/seed3", r"lr=(?P<agent__lr>[^/]+)/seed(?P<seed>\d+)$", "seed") == (
        "3",
        {"agent.lr": "0.001"},
    )
    seed, settings = match_folder("dqn/run_7", r"(?:(?P<setup>.+)/)?[^/]*?(?P<seed>\d+)$", "seed")
    assert (seed, settings) == ("7", {"setup": "dqn"})
    with pytest.raises(SourceError, match="does not match the pattern"):
        match_folder("nothing", r"seed(?P<seed>\d+)", "seed")
    with pytest.raises(SourceError, match="no group"):
        match_folder("lr=1", r"lr=(?P<lr>\d+)", "seed")


def _table(tmp_path: Path, name: str = "curves.csv", **columns) -> Path:
    rows = [
        {"run": f"{lr}-{seed}", "seed": seed, "lr": lr, "step": step, "return": float(step * (seed + 1) % 7)}
        for lr in (0.1, 0.2)
        for seed in range(3)
        for step in range(1, 11)
    ]
    frame = pd.DataFrame(rows).rename(columns=columns)
    path = tmp_path / name
    frame.to_parquet(path) if name.endswith(".parquet") else frame.to_csv(path, index=False)
    return path


def test_a_table_source_reads_csv_and_parquet_alike(tmp_path):
    csv = read(SourceSpec("table", path=[str(_table(tmp_path))]))
    parquet = read(SourceSpec("table", path=[str(_table(tmp_path, "curves.parquet"))]))
    assert csv.settings == ["lr"] and csv.table["run"].nunique() == 6 and len(csv.table) == 60
    pd.testing.assert_frame_equal(csv.table.drop(columns="source_path"), parquet.table.drop(columns="source_path"))
    assert csv.table["source_path"].iloc[0].endswith("curves.csv#0.1-0")


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (SourceSpec("wandb", path=["x"]), "unknown source 'wandb': one of mlflow, monitor, tensorboard, table"),
        (SourceSpec("table", path=["missing.csv"]), "no such file or folder"),
        (SourceSpec("table", path=["CURVES"], metric="reward"), r"no column \['reward'\]"),
        (SourceSpec("table", path=["CURVES"], seed="trial"), r"no column \['trial'\]"),
        (SourceSpec("table", path=["CURVES"], setup=["gamma"]), r"no setting \['gamma'\]"),
        (SourceSpec("monitor", path=["CURVES"]), "no files \\*monitor.csv"),
        (SourceSpec("tensorboard", path=[]), "give the path of its files"),
        (SourceSpec("mlflow"), "give the experiment to read"),
    ],
)
def test_bad_sources_get_a_clear_error(tmp_path, monkeypatch, spec, message):
    monkeypatch.chdir(tmp_path)
    _table(tmp_path, "CURVES.csv")
    spec.path = [p.replace("CURVES", str(tmp_path / "CURVES.csv")) for p in spec.path]
    if spec.source == "monitor":
        spec.path = [str(tmp_path)]
    with pytest.raises(SourceError, match=message):
        read(spec)


def test_bounds_come_from_the_keys_the_env_or_the_runs(tmp_path):
    curves = read(SourceSpec("table", path=[str(_table(tmp_path))]))
    assert bounds(curves, 0, 10, None) == (0.0, 10.0, "given")
    assert bounds(curves, None, None, "CartPole-v1")[:2] == (0.0, 500.0)
    with pytest.raises(SourceError, match="give r_min and r_max, or env_id"):
        bounds(curves, None, None, None)
    with pytest.raises(SourceError, match="unknown environment"):
        bounds(curves, None, None, "NoSuchEnv-v9")
    with pytest.raises(SourceError, match="give both"):
        bounds(curves, 0, None, None)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """One sqlite store for this module's MLflow tests (a fresh one costs seconds)."""
    return f"sqlite:///{tmp_path_factory.mktemp('store') / 'mlflow.db'}"


def test_import_writes_ui_runs_once_and_the_mlflow_source_reads_them_back(tmp_path, store):
    curves = read(SourceSpec("table", path=[str(_table(tmp_path))]))
    tracker = Tracker(store, "imported-table")
    new, held = import_runs(tracker, curves)
    assert len(new) == 6 and held == 0
    assert import_runs(tracker, curves) == ([], 6)  # the same files again: nothing added
    runs = tracker.client.search_runs([tracker.experiment_id], runs_filter(RunKind.IMPORTED))
    assert len(runs) == 6 and all(r.info.status == "FINISHED" for r in runs)
    assert {r.data.tags[Tag.SOURCE] for r in runs} == {"table"}
    assert {r.data.tags[Tag.SOURCE_PATH] for r in runs} == set(curves.table["source_path"])
    back = read(SourceSpec("mlflow", experiment="imported-table", metric="return"), tracker.client)
    mine = align(curves).jobs.set_index(["seed", "setup"])
    theirs = align(back).jobs.set_index(["seed", "setup"])
    for key, job in mine.iterrows():
        assert list(theirs.loc[key, "returns"]) == list(job["returns"])


def test_mlflow_runs_without_seed_or_metric_get_a_clear_error(store):
    client = MlflowClient(store)
    experiment = client.create_experiment("foreign")
    run = client.create_run(experiment)
    client.log_param(run.info.run_id, "lr", "0.1")
    client.log_metric(run.info.run_id, "reward", 1.0, step=1)
    client.set_terminated(run.info.run_id)
    with pytest.raises(SourceError, match="no param or tag 'seed' naming the seed"):
        read(SourceSpec("mlflow", experiment="foreign"), client)
    client.log_param(run.info.run_id, "seed", "1")
    with pytest.raises(SourceError, match=r"no run logs the metric 'episode_return'; they log \['reward'\]"):
        read(SourceSpec("mlflow", experiment="foreign"), client)
    with pytest.raises(SourceError, match="no experiment named 'absent'"):
        read(SourceSpec("mlflow", experiment="absent"), client)
    with pytest.raises(SourceError, match="source mlflow: Run with id=nope not found"):
        read(SourceSpec("mlflow", runs=["nope"]), client)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["source.kind=wandb"], "unknown source 'wandb'"),
        (["source.kind=table", "source.metric=reward"], "no column ['reward']"),
        (["source.kind=table", "source.seed=trial"], "no column ['trial']"),
        (["source.kind=table", "curves.axis=steps", "curves.min_fraction=2"], "empty curves"),
        (["source.kind=table"], "the return bounds (eqs. 5 and 8) are unknown"),
    ],
)
def test_the_command_says_what_is_wrong_and_writes_nothing(tmp_path, monkeypatch, overrides, message):
    csv = _table(tmp_path)
    store = f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    monkeypatch.setattr(sys, "argv", ["src.report", *overrides, f"source.path={csv}", store, f"out={tmp_path / 'o'}"])
    with pytest.raises(SystemExit) as exit_:
        report_command.main()
    assert message in str(exit_.value)
    assert not (tmp_path / "o").exists() and not (tmp_path / "mlruns").exists()


def _monitor_returns(folder: Path) -> np.ndarray:
    return pd.read_csv(folder / "monitor.csv", skiprows=1)["r"].to_numpy(dtype=float)


def _event_points(folder: Path, tag: str) -> tuple[np.ndarray, np.ndarray]:
    """A TensorBoard tag's (steps, values), read with tensorboard's own EventAccumulator (not tbparse)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    scalars = events.Scalars(tag)
    return np.array([s.step for s in scalars], dtype=float), np.array([s.value for s in scalars])


def _grid(points: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """The documented alignment on steps, computed again: from the latest first step to the earliest last one,
    as many points as the sparsest run has there, each run's latest value at or before each grid step."""
    start, end = max(s[0] for s, _ in points.values()), min(s[-1] for s, _ in points.values())
    n = min(int(((s >= start) & (s <= end)).sum()) for s, _ in points.values())
    grid = np.linspace(start, end, n)
    return {run: v[np.searchsorted(s, grid, side="right") - 1] for run, (s, v) in points.items()}


def _check_report(
    folder: Path, curves: dict[str, np.ndarray], setup_of: dict[str, str], r_max: float, factor: str = "lr"
) -> None:
    """The report's per-run s_conv (runs.csv) and per-setup s_exp (setups.csv, its ``factor`` column) against
    src.metrics on ``curves`` (run -> the curve the source files give, aligned as documented)."""
    runs = pd.read_csv(folder / "runs.csv")
    assert runs["skipped"].isna().all() if "skipped" in runs else True
    by_run = {Path(str(r)).as_posix(): row for r, row in runs.set_index("run_id").iterrows()}
    assert set(by_run) == set(curves)
    for run, curve in curves.items():
        assert by_run[run]["convergence_stability"] == pytest.approx(metrics.convergence_stability(curve, 0, r_max))
    setups = pd.read_csv(folder / "setups.csv")
    for level, group in pd.Series(setup_of).groupby(pd.Series(setup_of)):
        expected = metrics.experiment_stability(np.stack([curves[r] for r in group.index]), 0, r_max)
        chosen = setups[factor].astype(str) == level
        assert setups.loc[chosen, "experiment_stability"].item() == pytest.approx(expected)
    text = (folder / "report.md").read_text()
    assert "## Comparisons of every factor" in text and (folder / f"factor_{factor}.png").exists()


@pytest.mark.slow
def test_the_report_on_real_stable_baselines3_runs(tmp_path, monkeypatch, capsys):
    """SB3 DQN on CartPole-v1, 2 learning rates x 3 seeds, with Monitor and SB3's TensorBoard logger, and a plain
    loop logging to MLflow; each source imported and reported by the command, its per-run s_conv and per-setup
    s_exp checked against src.metrics on the source files."""
    from examples.sb3_dqn import plain_loop, train_run

    for lr in (1e-4, 1e-3):
        for seed in range(3):
            train_run(tmp_path / "sb3", lr, seed, 2500)
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"

    def command(out: str, *overrides: str) -> Path:
        store = f"mlflow.tracking_uri={uri}"
        argv = ["src.report", *overrides, store, f"out={tmp_path / out}", "curves.env_id=CartPole-v1"]
        monkeypatch.setattr(sys, "argv", argv)
        report_command.main()
        return tmp_path / out / "report"

    folders = {
        f"lr={lr}/seed{seed}": tmp_path / "sb3" / "monitor" / f"lr={lr}" / f"seed{seed}"
        for lr in ("0.0001", "0.001")
        for seed in range(3)
    }
    setup_of = {run: run.split("/")[0].removeprefix("lr=") for run in folders}
    pattern = r"source.pattern='lr=(?P<lr>[^/]+)/seed(?P<seed>\d+)'"
    monitor = ("source.kind=monitor", f"source.path={tmp_path / 'sb3' / 'monitor'}", pattern)
    # SB3 Monitor with the defaults: on environment steps, every run kept
    returns = {run: _monitor_returns(folder) for run, folder in folders.items()}
    steps = {
        run: pd.read_csv(f / "monitor.csv", skiprows=1)["l"].cumsum().to_numpy(float) for run, f in folders.items()
    }
    folder = command("monitor", *monitor, "mlflow.experiment=sb3")
    _check_report(folder, _grid({run: (steps[run], returns[run]) for run in folders}), setup_of, 500.0)
    assert "axis steps" in (folder / "report.md").read_text()
    # the same per episode (axis episodes: each run cut to the fewest episodes; min_fraction 0 keeps every run)
    n = min(map(len, returns.values()))
    keep = "curves.min_fraction=0"
    folder = command("monitor_episodes", *monitor, "curves.axis=episodes", keep, "source.import_runs=false")
    _check_report(folder, {run: r[:n] for run, r in returns.items()}, setup_of, 500.0)
    # importing the Monitor files again adds nothing; the imported runs report alike through the mlflow source
    command("again", *monitor, "mlflow.experiment=sb3")
    client = MlflowClient(uri)
    imported = client.search_runs([client.get_experiment_by_name("sb3").experiment_id], runs_filter(RunKind.IMPORTED))
    assert len(imported) == 6 and {r.data.tags[Tag.SOURCE] for r in imported} == {"monitor"}
    folder = command("mlflow", "source.kind=mlflow", "source.experiment=sb3", "source.setup=[lr]", keep)
    runs = pd.read_csv(folder / "runs.csv").set_index("seed")
    assert sorted(runs["convergence_stability"]) == pytest.approx(
        sorted(metrics.convergence_stability(r[:n], 0, 500) for r in returns.values())
    )
    # SB3's TensorBoard logger: rollout/ep_rew_mean on environment steps
    tb_root = tmp_path / "sb3" / "tb"
    tb = {f.parent.relative_to(tb_root).as_posix(): f.parent for f in tb_root.rglob("events.out.tfevents.*")}
    points = {run: _event_points(folder, "rollout/ep_rew_mean") for run, folder in tb.items()}
    tensorboard = ("source.kind=tensorboard", f"source.path={tb_root}", "curves.axis=steps", "mlflow.experiment=tb")
    folder = command("tb", *tensorboard, pattern[:-1] + r"_\d+$'")
    _check_report(folder, _grid(points), {run: run.split("/")[0].removeprefix("lr=") for run in tb}, 500.0)
    # a table of the Monitor files' episodes
    rows = [
        {"run": run, "seed": int(run[-1]), "lr": setup_of[run], "step": e + 1, "return": r}
        for run, curve in returns.items()
        for e, r in enumerate(curve)
    ]
    pd.DataFrame(rows).to_csv(tmp_path / "table.csv", index=False)
    table = ("source.kind=table", f"source.path={tmp_path / 'table.csv'}", "mlflow.experiment=table", keep)
    folder = command("table", *table)
    _check_report(folder, {run: r[:n] for run, r in returns.items()}, setup_of, 500.0)
    # a plain loop that logs to MLflow itself
    run_ids = plain_loop(uri, "plain-loop", range(3))
    folder = command("plain", "source.kind=mlflow", "source.experiment=plain-loop")
    history = {r: np.array([m.value for m in client.get_metric_history(r, "episode_return")]) for r in run_ids}
    runs = pd.read_csv(folder / "runs.csv").set_index("run_id")
    for run_id, curve in history.items():
        assert runs.at[run_id, "convergence_stability"] == pytest.approx(metrics.convergence_stability(curve, 0, 500))
    assert "noise" in (folder / "report.md").read_text()


def _write_monitor(folder: Path, lengths: list[int], returns: list[float]) -> None:
    """An SB3 Monitor file as SB3 2.9 writes it: a JSON header line, then r, l, t per episode."""
    folder.mkdir(parents=True)
    rows = "".join(f"{r},{n},{k + 1}.0\n" for k, (r, n) in enumerate(zip(returns, lengths, strict=True)))
    (folder / "monitor.csv").write_text('#{"t_start": 0.0, "env_id": "CartPole-v1"}\nr,l,t\n' + rows)


def _monitor_report(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Callable[..., Path]:
    """``python -m src.report`` on the Monitor folders ``tmp_path/runs/lr=LR/seedN``: report(out, *overrides) runs
    it into ``tmp_path/out``; the report folder."""
    store = f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    source = ["source.kind=monitor", f"source.path={tmp_path / 'runs'}", "source.import_runs=false", store]
    source.append("source.pattern='lr=(?P<lr>[^/]+)/seed(?P<seed>\\d+)$'")

    def report(out: str, *overrides: str) -> Path:
        monkeypatch.setattr(sys, "argv", ["src.report", *source, *overrides, f"out={tmp_path / out}"])
        report_command.main()
        return tmp_path / out / "report"

    return report


def test_monitor_runs_that_learn_are_kept_by_default_and_a_biased_cut_is_refused(tmp_path, monkeypatch):
    """Runs trained for 2,000 steps: the learners (lr 1e-3) finish 10 long episodes, the others 100 short ones. On
    episodes the learners would be left out as too short, all at one level: the defaults align on steps and keep
    them; an episodes axis stops with the bias named, unless min_fraction is set, which reports it."""
    rng = np.random.default_rng(0)
    for seed in range(3):
        _write_monitor(tmp_path / "runs" / "lr=0.001" / f"seed{seed}", [200] * 10, list(rng.uniform(150, 200, 10)))
        _write_monitor(tmp_path / "runs" / "lr=0.0001" / f"seed{seed}", [20] * 100, list(rng.uniform(15, 25, 100)))
    report = _monitor_report(tmp_path, monkeypatch)
    runs = pd.read_csv(report("default") / "runs.csv")
    assert len(runs) == 6 and ("skipped" not in runs or runs["skipped"].isna().all())
    with pytest.raises(SystemExit) as stopped:
        report("episodes", "curves.axis=episodes")
    assert "lr: all 3 runs left out are at lr=0.001" in str(stopped.value) and "curves.min_fraction" in str(
        stopped.value
    )
    assert not (tmp_path / "episodes").exists()
    text = (report("anyway", "curves.axis=episodes", "curves.min_fraction=0.5") / "report.md").read_text()
    assert "Biased comparison: lr: all 3 runs left out are at lr=0.001" in text


def test_runs_of_different_budgets_say_what_was_cut_and_a_short_one_keeps_its_settings(tmp_path, monkeypatch):
    """Monitor runs on steps: two lr 1e-3 runs trained 3,000 steps, one 2,400, one lr 1e-4 run only 1,000 (left out
    as too short, at one level). The stop names the one run and a remedy that fits the steps axis; reported anyway,
    the note names the run that sets the common length and how much of the others is cut, and runs.csv keeps the
    left-out run's lr."""
    for seed, steps in ((0, 3000), (1, 3000), (2, 2400)):
        _write_monitor(tmp_path / "runs" / "lr=0.001" / f"seed{seed}", [200] * (steps // 200), [150.0] * (steps // 200))
    for seed, steps in ((0, 3000), (1, 3000), (2, 1000)):
        _write_monitor(tmp_path / "runs" / "lr=0.0001" / f"seed{seed}", [20] * (steps // 20), [20.0] * (steps // 20))
    report = _monitor_report(tmp_path, monkeypatch)
    with pytest.raises(SystemExit) as stopped:
        report("default")
    said = str(stopped.value)
    assert "lr: the 1 run left out is at lr=0.0001" in said and "give the runs the same budget" in said
    assert "curves.axis=steps" not in said  # they are on steps already
    folder = report("anyway", "curves.min_fraction=0.5")
    text = (folder / "report.md").read_text()
    assert "Runs differ in length (2400 to 3000 environment steps logged): the common length is set by" in text
    assert "1 run left out, listed in runs.csv" in text
    assert "lr=0.001/seed2" in text and "so 4 of the 5 kept runs are cut, the longest by 20% of its 3000" in text
    runs = pd.read_csv(folder / "runs.csv")
    (left_out,) = runs[runs["skipped"].notna()].itertuples()
    assert left_out.seed == 2 and left_out.lr == 0.0001


def _write_zoo_run(folder: Path, args: dict, config: dict, episodes: list[list[tuple[float, int, float]]]) -> None:
    """A Zoo run folder as rl-zoo3 2.9 writes it: ``N.monitor.csv`` per env (r, l, t rows), and ``ENV/args.yml`` and
    ``ENV/config.yml`` dumped by PyYAML from OrderedDicts (the Zoo's ``_save_config``)."""
    from collections import OrderedDict

    import yaml

    params = folder / args["env"]
    params.mkdir(parents=True)
    (params / "args.yml").write_text(yaml.dump(OrderedDict(sorted(args.items()))))
    (params / "config.yml").write_text(yaml.dump(OrderedDict(sorted(config.items()))))
    for env, rows in enumerate(episodes):
        text = "".join(f"{r},{n},{t}\n" for r, n, t in rows)
        (folder / f"{env}.monitor.csv").write_text(f'#{{"t_start": 0.0, "env_id": "{args["env"]}"}}\nr,l,t\n{text}')


def test_zoo_logs_take_the_seed_from_args_yml_and_merge_the_envs(tmp_path, monkeypatch):
    """Two algos x two seeds, their EXPIDs in the other order than their seeds (as parallel runs take them): each run
    gets the seed of its args.yml, the algo as a setting, both envs' episodes merged in time order, and the
    hyperparameters only where its algo's runs vary them. The report compares the algos; run again, it imports
    nothing twice."""
    rng = np.random.default_rng(1)
    seeds = {("dqn", 1): 7, ("dqn", 2): 3, ("ppo", 1): 3, ("ppo", 2): 7}
    expected = {}
    for (algo, expid), seed in seeds.items():
        env_a = [(float(rng.uniform(10, 200)), 20, 2.0 * k + 1) for k in range(15)]
        env_b = [(float(rng.uniform(10, 200)), 25, 2.0 * k + 2) for k in range(15)]
        args = {"algo": algo, "env": "CartPole-v1", "seed": seed, "n_timesteps": -1, "hyperparams": None}
        config = {"learning_rate": 0.0023 if algo == "dqn" else 0.001, "policy_kwargs": "dict(net_arch=[256, 256])"}
        config |= {"n_steps": 32 * expid} if algo == "ppo" else {}  # a hyperparameter the ppo runs vary
        _write_zoo_run(tmp_path / "logs" / algo / f"CartPole-v1_{expid}", args, config, [env_a, env_b])
        merged = sorted(env_a + env_b, key=lambda row: row[2])  # SB3's load_results: by time
        expected[f"{algo}/CartPole-v1_{expid}"] = (
            seed,
            np.cumsum([n for _, n, _ in merged]),
            [r for r, _, _ in merged],
        )
    curves = read(SourceSpec("zoo", path=[str(tmp_path / "logs")]))
    assert curves.axis == "steps" and curves.source == "zoo"
    first = curves.table.drop_duplicates("run").set_index("run")
    assert {run: int(first.at[run, "seed"]) for run in first.index} == {run: e[0] for run, e in expected.items()}
    assert set(curves.settings) == {"algo", "env.id", "n_steps"}  # learning_rate only restates the algo
    assert first.at["dqn/CartPole-v1_1", "algo"] == "dqn" and first.at["ppo/CartPole-v1_2", "n_steps"] == "64"
    for run, (_, steps, returns) in expected.items():
        points = curves.table[curves.table["run"] == run]
        assert list(points["step"]) == list(steps) and list(points["return"]) == pytest.approx(returns)
    store = f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    argv = ["src.report", "source.kind=zoo", f"source.path={tmp_path / 'logs'}", "source.setup=[algo,env.id]", store]
    for out in ("first", "again"):
        monkeypatch.setattr(sys, "argv", [*argv, f"out={tmp_path / out}"])
        report_command.main()
    client = MlflowClient(store.split("=", 1)[1])
    imported = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id],
                                  runs_filter(RunKind.IMPORTED))  # fmt: skip
    assert len(imported) == 4 and {r.data.tags[Tag.SOURCE] for r in imported} == {"zoo"}
    text = (tmp_path / "again" / "report" / "report.md").read_text()
    assert "### algo" in text and "axis steps" in text
    # each report is a run of its own, its setups its children, and the imported runs the first one's setups'
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    reports = client.search_runs([experiment], runs_filter(RunKind.REPORT, status="FINISHED"))
    assert len(reports) == 2 and {r.data.tags[Tag.SOURCE] for r in reports} == {"zoo"}
    for r in reports:
        setups = client.search_runs([experiment], f"tags.`{Tag.PARENT}` = '{r.info.run_id}'")
        assert sorted(s.data.params["algo"] for s in setups) == ["dqn", "ppo"]
        assert all("convergence_stability_mean" in s.data.metrics for s in setups)
        assert any(k.startswith(("replication/", "seeds_to_find_margin")) for k in r.data.metrics)
        assert "report/report.md" in {f.path for f in client.list_artifacts(r.info.run_id, "report")}
    parents = {r.data.tags[Tag.PARENT] for r in imported}
    first = min(reports, key=lambda r: r.info.start_time)
    assert parents == {
        s.info.run_id for s in client.search_runs([experiment], f"tags.`{Tag.PARENT}` = '{first.info.run_id}'")
    }


def _zoo_monitor_curve(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """A Zoo run's curve read straight from its files: every env's Monitor episodes in time order (each file's
    ``t`` after its header's ``t_start``), at the environment steps done by each episode's end, and their returns."""
    episodes = []
    for file in sorted(folder.glob("*.monitor.csv")):
        header = json.loads(file.read_text().splitlines()[0].removeprefix("#"))
        table = pd.read_csv(file, skiprows=1)
        episodes.append(table.assign(t=table["t"] + header["t_start"]))
    merged = pd.concat(episodes).sort_values("t", kind="stable")
    return merged["l"].cumsum().to_numpy(float), merged["r"].to_numpy(float)


@pytest.mark.slow
def test_the_report_on_real_rl_zoo_logs(tmp_path, monkeypatch):
    """rl-zoo3 trains DQN and PPO on CartPole-v1 for 2,000 steps, seeds 7 then 3, so each algo's EXPID 1 holds
    seed 7. ``python -m src.report source.kind=zoo source.path=logs`` gives each run the seed of its args.yml,
    compares the algos, equals src.metrics on the Monitor files run by run (s_conv) and algo by algo (s_exp), and
    run again imports nothing twice. The evaluations read as the npz holds them."""
    pytest.importorskip("rl_zoo3")
    logs = tmp_path / "logs"

    def zoo(algo: str, seed: int) -> subprocess.Popen:
        command = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", "CartPole-v1", "--seed", str(seed),
                   "-n", "2000", "-f", str(logs), "--eval-freq", "1000", "--eval-episodes", "2", "--n-eval-envs", "1",
                   "--device", "cpu"]  # fmt: skip
        return subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    for seed in (7, 3):  # one run per algo at a time: each algo's runs take EXPIDs 1, 2 in this order
        started = [zoo(algo, seed) for algo in ("dqn", "ppo")]
        outputs = [z.communicate(timeout=600)[0] for z in started]
        assert [z.returncode for z in started] == [0, 0], [o[-2000:] for o in outputs]
    folders = {f"{algo}/CartPole-v1_{expid}": logs / algo / f"CartPole-v1_{expid}" for algo in ("dqn", "ppo")
               for expid in (1, 2)}  # fmt: skip
    assert sorted(p.relative_to(logs).as_posix() for p in logs.glob("*/*") if p.is_dir()) == sorted(folders)
    curves = read(SourceSpec("zoo", path=[str(logs)]))
    first = curves.table.drop_duplicates("run").set_index("run")
    assert {run: int(first.at[run, "seed"]) for run in folders} == {
        "dqn/CartPole-v1_1": 7, "dqn/CartPole-v1_2": 3, "ppo/CartPole-v1_1": 7, "ppo/CartPole-v1_2": 3,
    }  # fmt: skip
    assert {run: first.at[run, "algo"] for run in folders} == {run: run.split("/")[0] for run in folders}
    evaluations = read(SourceSpec("zoo", path=[str(logs)], metric="eval")).table
    for run, folder in folders.items():
        with np.load(folder / "evaluations.npz") as npz:
            points = evaluations[evaluations["run"] == run]
            assert list(points["step"]) == list(npz["timesteps"])
            assert list(points["return"]) == pytest.approx(list(npz["results"].mean(axis=1)))
    store = f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    for out in ("first", "again"):  # the command a user types, twice
        argv = ["src.report", "source.kind=zoo", f"source.path={logs}", store, f"out={tmp_path / out}"]
        monkeypatch.setattr(sys, "argv", argv)
        report_command.main()
    folder = tmp_path / "again" / "report"
    points = {run: _zoo_monitor_curve(f) for run, f in folders.items()}
    _check_report(folder, _grid(points), {run: run.split("/")[0] for run in folders}, 500.0, factor="algo")
    assert "### algo" in (folder / "report.md").read_text()
    client = MlflowClient(store.split("=", 1)[1])
    imported = client.search_runs([client.get_experiment_by_name("ddqn-stability").experiment_id],
                                  runs_filter(RunKind.IMPORTED))  # fmt: skip
    assert sorted((r.data.params["algo"], r.data.params["seed"]) for r in imported) == [
        ("dqn", "3"), ("dqn", "7"), ("ppo", "3"), ("ppo", "7"),
    ]  # fmt: skip


def test_zoo_evaluations_are_a_second_curve_and_bad_zoo_folders_say_what_is_wrong(tmp_path):
    args = {"algo": "dqn", "env": "CartPole-v1", "seed": 0}
    _write_zoo_run(tmp_path / "logs" / "dqn" / "CartPole-v1_1", args, {}, [[(10.0, 10, 1.0), (20.0, 12, 2.0)]])
    folder = tmp_path / "logs" / "dqn" / "CartPole-v1_1"
    with pytest.raises(SourceError, match="no evaluations.npz"):
        read(SourceSpec("zoo", path=[str(tmp_path / "logs")], metric="eval"))
    np.savez(folder / "evaluations.npz", timesteps=np.array([100, 200]), results=np.array([[10.0, 20.0], [30.0, 50.0]]))
    curves = read(SourceSpec("zoo", path=[str(tmp_path / "logs")], metric="eval"))
    assert list(curves.table["step"]) == [100, 200] and list(curves.table["return"]) == [15.0, 40.0]
    (folder / "CartPole-v1" / "args.yml").write_text("- not a mapping\n")
    with pytest.raises(SourceError, match="the Zoo writes a mapping here"):
        read(SourceSpec("zoo", path=[str(tmp_path / "logs")]))
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="no Zoo run folders"):
        read(SourceSpec("zoo", path=[str(tmp_path / "empty")]))


def test_cleanrl_runs_get_their_seed_from_cleanrls_folder_name(tmp_path, monkeypatch):
    """TensorBoard logs as CleanRL's dqn.py writes them (torch's SummaryWriter into
    runs/{env_id}__{exp_name}__{seed}__{unix time}, charts/episodic_return at global_step): the seed is the third
    field, not the trailing timestamp, env id and exp_name are settings, and the metric is CleanRL's by default."""
    from torch.utils.tensorboard import SummaryWriter

    rng = np.random.default_rng(3)
    written = {}
    for exp_name in ("dqn", "dqn_atari_lr"):
        for seed in (1, 2):
            run = f"CartPole-v1__{exp_name}__{seed}__{1766500000 + 7 * seed + len(exp_name)}"
            writer = SummaryWriter(str(tmp_path / "runs" / run))
            writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n|seed|{seed}|")
            steps = np.cumsum(rng.integers(10, 60, 30))
            returns = rng.uniform(10, 200, 30)
            for step, value in zip(steps, returns, strict=True):
                writer.add_scalar("charts/episodic_return", float(value), int(step))
                writer.add_scalar("losses/td_loss", float(value) / 100, int(step))
            writer.close()
            written[run] = (seed, exp_name, steps, returns)
    curves = read(SourceSpec("tensorboard", path=[str(tmp_path / "runs")]))
    assert curves.metric == "charts/episodic_return" and curves.axis == "steps"
    first = curves.table.drop_duplicates("run").set_index("run")
    for run, (seed, exp_name, steps, returns) in written.items():
        assert (int(first.at[run, "seed"]), first.at[run, "exp_name"], first.at[run, "env.id"]) == (
            seed, exp_name, "CartPole-v1"
        )  # fmt: skip
        points = curves.table[curves.table["run"] == run]
        assert list(points["step"]) == list(steps) and list(points["return"]) == pytest.approx(list(returns))
    store = f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    argv = ["src.report", "source.kind=tensorboard", f"source.path={tmp_path / 'runs'}", store, f"out={tmp_path}"]
    monkeypatch.setattr(sys, "argv", argv)
    report_command.main()
    runs = pd.read_csv(tmp_path / "report" / "runs.csv")
    assert sorted(runs["seed"]) == [1, 1, 2, 2] and "### exp_name" in (tmp_path / "report" / "report.md").read_text()


def test_a_factors_named_levels_label_its_axis(tmp_path, monkeypatch):
    """Levels that are not numbers (algos) are evenly spaced and named on the axis; numbers stay on a number axis."""
    from matplotlib import pyplot

    from src.analysis.figures import factor_levels

    shown = []
    monkeypatch.setattr(pyplot, "close", lambda fig: shown.append(fig))
    row = {"metric": "s_conv", "mean": 0.5, "low": 0.4, "high": 0.6}
    for names in (["DDQN (this project)", "SB3 DQN (RL Zoo)"], ["10", "50"]):
        levels = pd.DataFrame([row | {"level": n, "best": k == 0} for k, n in enumerate(names)])
        factor_levels("algo", levels, tmp_path / "levels.png")
    named, numeric = (fig.axes[0] for fig in shown)
    assert [t.get_text() for t in named.get_xticklabels()] == ["DDQN (this project)", "SB3 DQN (RL Zoo)"]
    assert numeric.get_xlim()[0] < 10 < 50 < numeric.get_xlim()[1]  # at their values
