"""Chan et al.'s metrics and the statistics, against hand-computed values; the report on curves from a CSV."""

import multiprocessing
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from mlflow.tracking import MlflowClient
from scipy import stats as scipy_stats

from src.analysis import metrics, parallel, stats, tables
from src.analysis.aligned import align
from src.analysis.jobs import outcome_table
from src.analysis.report_files import write_outputs
from src.analysis.tables import analyze, setup_metrics
from src.sources.read import SourceSpec, read
from src.tracking.run_schema import RunKind, Tag, runs_filter

CURVE = np.array([0, 10, 5, 20, 15, 30, 10, 40, 50, 45.0])  # diffs 10 -5 15 -5 15 -20 30 10 -5
ROOT = Path(__file__).resolve().parents[1]


def test_chan_metrics_by_hand():
    # windows of 3 differences: IQRs by numpy's linear percentiles
    windows = [[10, -5, 15], [-5, 15, -5], [15, -5, 15], [-5, 15, -20], [15, -20, 30], [-20, 30, 10], [30, 10, -5]]
    expected = np.mean([np.percentile(w, 75) - np.percentile(w, 25) for w in windows])
    assert metrics.dispersion_across_time(CURVE, 0, 200, window=3) == pytest.approx(expected)
    # the 20th-percentile threshold is -5, tied three times: the reference keeps every tie (-20, -5, -5, -5)
    assert metrics.short_term_risk(CURVE, 0, 200, alpha=0.2) == pytest.approx((-20 - 5 - 5 - 5) / 4)
    assert metrics.max_drawdown(CURVE, 0, 200) == 20  # from 30 down to 10
    assert metrics.drawdown_risk(CURVE, 0, 200, alpha=0.2) == pytest.approx((20 + 5 + 5 + 5) / 4)  # ties kept
    assert metrics.final_return(CURVE, 0, 200, last=2) == 47.5
    assert metrics.normalized_auc([0, 100, 200], 0, 200) == pytest.approx(0.5)
    assert metrics.iqm([1, 2, 3, 4, 5, 6, 7, 100]) == 4.5


def test_across_runs_by_hand():
    runs = [[0, 10, 20], [10, 10, 30], [20, 40, 0], [30, 10, 10]]
    # IQR across runs per episode: [0,10,20,30] -> 15; [10,10,40,10] -> 7.5; [20,30,0,10] -> 15
    np.testing.assert_allclose(metrics.dispersion_across_runs(runs, 0, 200), [15, 7.5, 15])
    assert metrics.risk_across_runs(runs, 0, 200, alpha=0.5) == pytest.approx(5)  # worst 2 finals: 0, 10
    smooth = metrics.dispersion_across_runs(np.tile(CURVE, (3, 1)) + [[0], [5], [10]], 0, 200, low_pass=0.2)
    np.testing.assert_allclose(smooth, 5.0)  # shifted copies: the filter keeps the offsets


@given(arrays(np.float64, 12, elements=st.floats(0, 200)))
def test_chan_properties(curve):
    assert metrics.max_drawdown(curve, 0, 200) >= 0
    assert metrics.drawdown_risk(curve, 0, 200) <= metrics.max_drawdown(curve, 0, 200) + 1e-9
    assert metrics.short_term_risk(curve, 0, 200) <= np.diff(curve).mean() + 1e-9
    assert 0 <= metrics.normalized_auc(curve, 0, 200) <= 1


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: metrics.dispersion_across_time(CURVE, 0, 200, window=20), "window"),
        (lambda: metrics.short_term_risk(CURVE, 0, 200, alpha=0), "alpha"),
        (lambda: metrics.dispersion_across_runs([CURVE, CURVE], 0, 200, low_pass=0.7), "low_pass"),
        (lambda: metrics.max_drawdown([1.0, np.nan], 0, 200), "NaN"),
        (lambda: metrics.iqm([]), "finite"),
        (lambda: stats.t_interval([1.0]), "at least 2"),
        (lambda: stats.experiment_stability_ci([CURVE, CURVE], 0, 200), "at least 3 seeds"),
    ],
)
def test_bad_input(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_statistics_by_hand():
    eta, p = stats.variance_explained([1, 2, 3, 4, 5, 6], [0, 0, 0, 1, 1, 1])
    assert eta == pytest.approx(13.5 / 17.5) and p < 0.05
    values = [0.9, 0.95, 0.92, 0.97, 0.93]  # mean 0.934, sd 0.027019, t(0.975, 4) = 2.776445
    half = 2.7764451051977987 * 0.027018512172212586 / np.sqrt(5)
    assert stats.t_interval(values) == pytest.approx((0.934 - half, 0.934 + half))
    assert stats.t_interval([2.0, 2.0, 2.0]) == (2.0, 2.0)


def test_benjamini_yekutieli_by_hand_and_as_scipy():
    # M = 3, c(3) = 11/6, M c(M) = 5.5: p * 5.5 / rank for ranks 1, 3, 2 is 0.0055, 0.0733, 0.055 (already monotone)
    adjusted, level = stats.benjamini_yekutieli([0.001, 0.04, 0.02], 0.05)
    np.testing.assert_allclose(adjusted, [0.0055, 0.04 * 5.5 / 3, 0.055])
    assert level == pytest.approx(1 * 0.05 / 5.5)  # one rejected: its intervals at 1 - 0.05 / (3 c(3))
    # a NaN p (a test the draw could not make) is not one of the family
    adjusted, _ = stats.benjamini_yekutieli([0.001, np.nan, 0.02], 0.05)
    np.testing.assert_allclose(adjusted[[0, 2]], scipy_stats.false_discovery_control([0.001, 0.02], method="by"))
    assert np.isnan(adjusted[1])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=1, max_size=40), st.floats(0.001, 0.2))
def test_benjamini_yekutieli_rejects_exactly_where_its_level_admits(p, q):
    """The adjusted p equals scipy's, and a test rejects (adjusted p < q) exactly where its p is at most the level
    of the intervals: so an interval at that level excludes 0 exactly on the rejected rows."""
    adjusted, level = stats.benjamini_yekutieli(p, q)
    np.testing.assert_allclose(adjusted, scipy_stats.false_discovery_control(p, method="by"), rtol=1e-12, atol=1e-300)
    assert ((np.asarray(p) < level) == (adjusted < q)).all()


def test_jackknife_avoids_duplicate_pairs():
    rng = np.random.default_rng(0)
    curves = rng.uniform(0, 200, (6, 30))
    estimate, low, high = stats.experiment_stability_ci(curves, 0, 200)
    assert estimate == pytest.approx(metrics.experiment_stability(curves, 0, 200))
    assert low < estimate < high
    direct = stats.jackknife_ci(curves, lambda c: metrics.experiment_stability(c, 0, 200))
    np.testing.assert_allclose((estimate, low, high), direct, rtol=1e-12)
    # a naive bootstrap over seeds pairs seeds with their copies (distance 0) and is biased upwards
    naive = [metrics.experiment_stability(curves[rng.integers(0, 6, 6)], 0, 200) for _ in range(300)]
    assert np.mean(naive) > estimate


def curves_csv(tmp_path: Path) -> Path:
    """Learning curves of 2 setups x 4 seeds in the CSV format other tools export."""
    rng = np.random.default_rng(1)
    rows = []
    for batch in (10, 150):
        for seed in range(4):
            curve = np.clip(np.cumsum(rng.normal(2 if batch == 10 else 0, 10 if batch == 10 else 40, 20)) + 50, 0, 200)
            rows += [
                {
                    "run_id": f"{batch}-{seed}",
                    "seed": seed,
                    "episode": e + 1,
                    "return": r,
                    "agent.batch_size": batch,
                    "replay.capacity": 500,
                }
                for e, r in enumerate(curve)
            ]
    path = tmp_path / "curves.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


def test_setup_metrics_and_csv_report(tmp_path):
    path = curves_csv(tmp_path)
    jobs = align(read(SourceSpec("table", path=[str(path)], run_column="run_id", step_column="episode"))).jobs
    assert len(jobs) == 8 and sorted(jobs["seed"]) == [0, 0, 1, 1, 2, 2, 3, 3]
    table = analyze(jobs, 0, 200)
    assert len(table) == 2
    curves = np.stack(jobs[jobs["params"].map(lambda p: p["agent.batch_size"]) == "10"]["returns"].to_list())
    values = setup_metrics(curves, 0, 200)
    assert values["convergence_stability_ci_low"] <= values["convergence_stability_mean"]
    for name in ("dispersion_across_time_mean", "max_drawdown_mean", "dispersion_across_runs", "risk_across_runs"):
        base = name.removesuffix("_mean")
        assert values[f"{base}_ci_low"] <= values[name] <= values[f"{base}_ci_high"]
    assert (
        values["experiment_stability_ci_low"]
        <= values["experiment_stability"]
        <= values["experiment_stability_ci_high"]
    )


@pytest.mark.slow
def test_the_report_command_on_a_csv_writes_only_its_report(tmp_path):
    path = curves_csv(tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    out = subprocess.run(
        [sys.executable, "-m", "src.report", "source.kind=table", f"source.path={path}", "source.run_column=run_id"]
        + ["source.step_column=episode", "source.import_runs=false", "curves.r_min=0", "curves.r_max=200"]
        + [f"out={tmp_path}"],
        cwd=work,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    text = (tmp_path / "report" / "report.md").read_text()
    assert out.stdout.strip() == text.strip()  # it prints the report; its logs go to stderr
    assert "Claim 2: minibatch 10 is the most stable" in text and "paired t-test over the seeds" in text
    assert (tmp_path / "report" / "learning_curves.png").exists()
    # Hydra writes nothing of its own: no outputs/ in the working folder, no .hydra/ or log beside the report; the
    # working folder holds the default MLflow store, with the report's run
    assert [p.name for p in work.iterdir()] == ["mlruns"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["curves.csv", "report", "work"]
    client = MlflowClient(f"sqlite:///{work / 'mlruns' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    (run,) = client.search_runs([experiment], runs_filter(RunKind.REPORT))
    assert run.info.status == "FINISHED" and run.data.tags[Tag.SOURCE] == "table"


def test_jackknife_of_the_mean_is_the_standard_error():
    curves = np.array([[1.0, 3.0], [4.0, 6.0], [8.0, 8.0], [2.0, 2.0]])  # run means 2, 5, 8, 2
    estimate, low, high = stats.jackknife_ci(curves, lambda c: c.mean())
    run_means = curves.mean(axis=1)
    se = run_means.std(ddof=1) / np.sqrt(4)
    half = scipy_stats.t.ppf(0.975, 3) * se
    assert estimate == pytest.approx(4.25) and (low, high) == pytest.approx((4.25 - half, 4.25 + half))


def test_diverged_seeds_are_counted_and_left_out_of_every_metric(tmp_path):
    rng = np.random.default_rng(0)
    curves = [rng.uniform(0, 200, 10) for _ in range(4)]
    flat = np.full(10, 9.0)  # a diverged agent's returns: flat, so it would score as perfectly stable
    rows = [
        {"run_id": str(k), "seed": k, "setup": "a", "params": {"x": "1"}, "returns": c, "diverged": False}
        for k, c in enumerate(curves)
    ]
    jobs = pd.DataFrame([*rows, {**rows[0], "run_id": "d", "seed": 9, "returns": flat, "diverged": True}])
    (row,) = analyze(jobs, 0, 200).to_dict("records")
    expected = setup_metrics(np.stack(curves), 0, 200)
    assert row["n_diverged"] == 1 and row["n_seeds"] == 4 and row["seeds"] == "0,1,2,3"
    assert row["convergence_stability_mean"] == pytest.approx(expected["convergence_stability_mean"])
    assert row["experiment_stability"] == pytest.approx(expected["experiment_stability"])
    # 1 of 5 runs: the exact (Clopper-Pearson) 95 % CI of 1/5 is [0.00505, 0.71641]
    assert row["divergence_rate"] == pytest.approx(0.2)
    assert (row["divergence_rate_ci_low"], row["divergence_rate_ci_high"]) == pytest.approx(
        (0.0050508, 0.7164179), rel=1e-5
    )
    write_outputs(analyze(jobs, 0, 200), jobs, tmp_path, 0, 200)
    text = (tmp_path / "report.md").read_text()
    assert "1 runs diverged" in text and "every verdict counts a diverged run at each metric's worst value" in text
    assert "Sensitivity, with the diverged runs left out instead:" in text


def test_the_job_table_has_one_order_whatever_order_the_runs_arrived_in():
    """Workers finish in any order: the report's setups and seeds come out in one order, params as numbers."""
    from types import SimpleNamespace

    grid = [(batch, capacity, seed) for batch in ("150", "10", "50") for capacity in ("1000", "50") for seed in (1, 0)]
    params = {"env.r_min": "0", "env.r_max": "200", "agent.kind": "ddqn"}
    outcomes = [
        SimpleNamespace(run_id=f"{b}-{c}-{k}", episode_return=np.full(4, float(k)), summary={},
                        params={**params, "agent.batch_size": b, "replay.capacity": c, "seed": str(k)})
        for b, c, k in grid
    ]  # fmt: skip
    tables = [outcome_table(order) for order in (outcomes, outcomes[::-1], outcomes[3:] + outcomes[:3])]
    for other in tables[1:]:
        assert list(other["run_id"]) == list(tables[0]["run_id"])
    expected = [f"{b}-{c}-{k}" for b in ("10", "50", "150") for c in ("50", "1000") for k in (0, 1)]
    assert list(tables[0]["run_id"]) == expected


def test_setups_analyzed_in_worker_processes_are_those_analyzed_here(monkeypatch):
    """With enough setups the report's per-setup statistics run in forked workers: the same table, to the bit."""
    rng = np.random.default_rng(3)
    grid = [(s, k) for s in range(20) for k in range(3)]
    rows = [{"run_id": f"{s}-{k}", "seed": k, "setup": f"s{s}", "params": {"x": str(s)}} for s, k in grid]
    jobs = pd.DataFrame([{**row, "returns": rng.uniform(0, 200, 8)} for row in rows])
    parallel = analyze(jobs, 0, 200)
    monkeypatch.setattr(tables, "parallel_map", lambda function, items: [function(item) for item in items])
    pd.testing.assert_frame_equal(parallel, analyze(jobs, 0, 200), check_exact=True)
    assert list(parallel["setup"]) == [f"s{s}" for s in range(20)]
    assert tables.parallel_map(abs, list(range(-40, 0))) == list(range(40, 0, -1))


def _dies_on_three(item: int) -> int:
    if item == 3:
        os.kill(os.getpid(), signal.SIGKILL)  # what the OOM killer does
    return item


def test_a_report_worker_that_dies_raises_instead_of_waiting_for_good(monkeypatch):
    """The pool raises and ends its other workers, with the sweep's SIGTERM handler in place as in a sweep's
    report (its workers reset it: a terminated worker that turned SIGTERM into KeyboardInterrupt between two items
    went on waiting for the next one, and the pool's shutdown waited for it for good)."""
    from concurrent.futures.process import BrokenProcessPool

    from src.sweep import _raise_keyboard_interrupt

    previous = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    try:
        with pytest.raises(BrokenProcessPool):
            parallel.parallel_map(_dies_on_three, list(range(8)), per_worker=1)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert multiprocessing.active_children() == []


def test_the_reports_workers_exit_on_their_own(monkeypatch):
    """A sweep turns SIGTERM into KeyboardInterrupt (src.sweep) and forked workers inherit that: a pool that
    terminated its workers printed a traceback per worker after every large report. They are joined instead."""
    import multiprocessing.context

    terminated = []
    monkeypatch.setattr(multiprocessing.context.ForkProcess, "terminate", lambda process: terminated.append(process))
    assert parallel.parallel_map(abs, list(range(-40, 0))) == list(range(40, 0, -1))
    assert terminated == []


def test_the_reports_workers_inherit_the_function_unpickled():
    """What the function binds (a 1,000-seed panel of 608 MB) reaches the workers through the fork: a function that
    cannot be pickled runs there, and a map inside a mapped function finds its own."""
    offset = np.arange(3)
    shifted = parallel.parallel_map(lambda x: int(x + offset.sum()), list(range(4)), per_worker=1)
    assert shifted == [3, 4, 5, 6]
    assert parallel._TASK is None

    def nested(x: int) -> list[int]:
        return parallel.parallel_map(lambda y: x * y, [1, 2], per_worker=1)

    assert parallel.parallel_map(nested, [1, 2], per_worker=1) == [[1, 2], [2, 4]]
