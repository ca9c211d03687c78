"""What users see: MLflow's UI and optuna-dashboard on a small sweep and study, in headless Chromium (Debian's
``chromium``, which ``.ci/run`` installs; Playwright cannot download browsers here). Screenshots go to
``test-output/``."""

import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from src.tracking.run_schema import Tag
from tests.conftest import failed, free_port, mlflow_ui, serving
from tests.test_optuna import study_command
from tests.test_sweep import multirun

playwright = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.slow
OUTPUT = Path(__file__).resolve().parents[1] / "test-output"


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium")
    assert chromium, "Chromium is not installed: apt-get install -y chromium (.ci/run does)"
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True, args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture
def page(browser, request):
    """A fresh browser page. If the test fails, what it showed: a screenshot in ``test-output/failed-*.png`` and
    the page's address and text in the test's output (CI's log shows them)."""
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    yield page
    if failed(request.node):
        screenshot(page, f"failed-{request.node.name}")
        print(f"the page at failure: {page.url}\n{page.inner_text('body')[:3000]}")
    page.close()


def screenshot(page, name: str) -> None:
    OUTPUT.mkdir(exist_ok=True)
    page.screenshot(path=OUTPUT / f"{name}.png")


def expand(page, run_name: str) -> None:
    """Click the expander of the run's row in MLflow's runs table: its child runs show beneath it."""
    row = page.locator("[role=row]").filter(has=page.get_by_text(run_name, exact=True))
    row.locator("button[data-component-id*='runnamecellrenderer']").first.click()


def listed(page, names: list[str]) -> list[str]:
    """The run names of the runs table's rows, top to bottom (the grid positions its rows by ``row-index``)."""
    rows = page.locator("[role=row][row-index]").evaluate_all(
        "rows => rows.map(row => [Number(row.getAttribute('row-index')), row.innerText.split('\\n')])"
    )
    named = {index: line for index, lines in rows for line in lines if line in names}
    return [named[index] for index in sorted(named)]


def test_mlflow_ui_shows_the_sweep_its_setups_their_seeds_and_charts(tmp_path, tracking_uri, page):
    out = multirun(tmp_path, tracking_uri, "train.episodes=20")
    link = re.search(r"then (http://127\.0\.0\.1:5000/\S+)", out).group(1)  # the sweep's closing line gives it
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    (sweep,) = client.search_runs([experiment.experiment_id], "tags.run_kind = 'sweep'")
    with mlflow_ui(tmp_path, tracking_uri) as ui:
        page.goto(link.replace("http://127.0.0.1:5000", ui.url))
        page.get_by_text(sweep.info.run_name, exact=True).wait_for(timeout=120_000)  # the first screen, on a busy CI
        body = page.inner_text("body")
        assert "/runs" in page.url and "Model registry" in body and "first trace" not in body  # model training
        names = [r.info.run_name for r in client.search_runs([experiment.experiment_id])]
        expand(page, sweep.info.run_name)  # its setups, in grid order
        page.get_by_text("cap50-b10", exact=True).wait_for(timeout=30_000)
        setups = ["cap50-b10", "cap50-b50", "cap100-b10", "cap100-b50"]
        assert listed(page, names) == [sweep.info.run_name, *setups]
        expand(page, "cap50-b10")  # a setup's seeds, in seed order
        page.get_by_text("cap50-b10-s0", exact=True).wait_for(timeout=30_000)
        seeds = ["cap50-b10-s0", "cap50-b10-s1", "cap50-b10-s2"]
        assert listed(page, names) == [sweep.info.run_name, setups[0], *seeds, *setups[1:]]
        screenshot(page, "mlflow_runs")

        page.get_by_text("cap50-b10-s0", exact=True).click()  # the job's run page, then its metric charts
        breadcrumb = playwright.expect(page.get_by_test_id("experiment-observatory-link-runs"))
        breadcrumb.to_have_text("Evaluations", timeout=60_000)  # the URL's mode did not stick to the run page ...
        page.get_by_text("Model training", exact=True).click()  # ... this click does (README), back to the table
        page.get_by_text("cap50-b10-s0", exact=True).click()
        breadcrumb.to_have_text("Runs", timeout=60_000)
        page.get_by_text("Model metrics").first.click()
        page.get_by_text("episode_return", exact=True).first.wait_for(timeout=60_000)
        charts = page.locator(".js-plotly-plot")
        charts.nth(4).wait_for(timeout=60_000)  # they draw one by one: episode_return ... grad_steps, temperature
        assert page.locator(".js-plotly-plot .scatterlayer path").count() > 0  # a drawn curve, not an empty frame
        screenshot(page, "mlflow_job_metrics")


SHOWN = "p => [...document.querySelectorAll('[role=row][row-index]')].filter(r => r.innerText.includes(p)).length"


def test_mlflow_ui_lists_the_sweep_first_and_its_setups_in_grid_order_at_100_seeds(tmp_path, tracking_uri, page):
    """MLflow's runs table loads the newest runs first, 100 at a time: 400 job runs must not bury their parents.
    The first screen is the sweep run alone; expanded, its setups in grid order; the first setup expanded, its
    seeds, which load together (each "Load more" brings the next 100 runs: one more holds the 100 seeds after the
    5 parents). The seconds until a setup's 100 seeds show are printed."""
    multirun(tmp_path, tracking_uri, "train.episodes=3", "seed=range(100)", "mlflow.log_curve_png=false")
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    (sweep,) = client.search_runs([experiment.experiment_id], "tags.run_kind = 'sweep'")
    names = [r.info.run_name for r in client.search_runs([experiment.experiment_id], max_results=1000)]
    assert len(names) == 1 + 4 + 400
    setups = ["cap50-b10", "cap50-b50", "cap100-b10", "cap100-b50"]
    with mlflow_ui(tmp_path, tracking_uri) as ui:
        start = time.perf_counter()
        page.goto(f"{ui.url}/#/experiments/{experiment.experiment_id}/runs?workflowType=machine_learning")
        page.get_by_text(sweep.info.run_name, exact=True).wait_for(timeout=120_000)  # the first screen, on a busy CI
        assert listed(page, names) == [sweep.info.run_name]  # no setup or job run on top: all nested
        expand(page, sweep.info.run_name)
        page.get_by_text(setups[-1], exact=True).wait_for(timeout=30_000)
        assert listed(page, names) == [sweep.info.run_name, *setups]
        screenshot(page, "mlflow_runs_100_seeds")
        expand(page, setups[0])
        seeds = [f"{setups[0]}-s{seed}" for seed in range(100)]
        page.get_by_text(seeds[0], exact=True).wait_for(timeout=30_000)
        prefix = f"{setups[0]}-s"
        for _ in range(1):  # the runs after the sweep's: the first setup's seeds, then the next setup's
            count = page.evaluate(SHOWN, prefix)
            if count == len(seeds):
                break
            page.get_by_role("button", name="Load more").click()  # the next 100 runs: more of its seeds
            page.wait_for_function(f"p => ({SHOWN})(p) > {count}", arg=prefix, timeout=60_000)
        assert listed(page, names) == [sweep.info.run_name, setups[0], *seeds, *setups[1:]]
        print(f"a setup's 100 seeds shown {time.perf_counter() - start:.1f} s after the page was opened")


def test_optuna_dashboard_shows_the_study(tmp_path, tracking_uri, page):
    pytest.importorskip("optuna_dashboard")
    study_command(tmp_path, tracking_uri)
    port, storage = free_port(), f"sqlite:///{tmp_path / 'optuna.db'}"
    command = [shutil.which("optuna-dashboard"), storage, "--host", "127.0.0.1", "--port", str(port)]
    with serving(command, f"http://127.0.0.1:{port}/api/studies", tmp_path):
        page.goto(f"http://127.0.0.1:{port}/dashboard")
        page.get_by_text("1. stability", exact=True).click()
        page.locator(".js-plotly-plot .scatterlayer path").first.wait_for(timeout=60_000)  # the history, drawn
        page.get_by_text("Hyperparameter Importance").first.wait_for(timeout=60_000)  # the page's last panels
        page.get_by_text("agent.lr").first.wait_for(timeout=60_000)
        body = page.inner_text("body")
        assert "stability (id=1)" in body and "Hyperparameter Importance" in body and "agent.lr" in body
        screenshot(page, "optuna_dashboard_study")


def test_mlflow_ui_shows_a_foreign_report_with_its_setups_and_seeds(tmp_path, tracking_uri, page, monkeypatch):
    """``python -m src.report`` on SB3 Monitor folders (2 learning rates x 3 seeds) imports the runs and makes a
    report run: in MLflow's UI it is the one top-level row, its setups beneath it, and a setup's seeds beneath that."""
    from src import report as report_command
    from tests.test_sources import _write_monitor

    rng = np.random.default_rng(0)
    for lr in ("0.001", "0.0001"):
        for seed in range(3):
            _write_monitor(tmp_path / "runs" / f"lr={lr}" / f"seed{seed}", [20] * 30, list(rng.uniform(10, 50, 30)))
    argv = ["src.report", "source.kind=monitor", f"source.path={tmp_path / 'runs'}", f"out={tmp_path / 'out'}",
            "source.pattern='lr=(?P<lr>[^/]+)/seed(?P<seed>\\d+)$'", f"mlflow.tracking_uri={tracking_uri}"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    report_command.main()
    client = MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    runs = client.search_runs([experiment], max_results=1000)
    names = [r.info.run_name for r in runs]
    (report,) = [r for r in runs if r.data.tags["run_kind"] == "report"]
    children = {r.info.run_id: r for r in runs if r.data.tags.get(Tag.PARENT) == report.info.run_id}
    setups = sorted(r.info.run_name for r in children.values())
    assert len(runs) == 1 + 2 + 6 and len(setups) == 2
    assert [name.split("-")[0] for name in setups] == ["lr=0.0001", "lr=0.001"]  # the factor first: the UI cuts
    (setup,) = [r for r in children.values() if r.info.run_name == setups[0]]
    seeds = sorted(
        (r for r in runs if r.data.tags.get(Tag.PARENT) == setup.info.run_id), key=lambda r: int(r.data.params["seed"])
    )
    assert [r.data.params["seed"] for r in seeds] == ["0", "1", "2"]
    assert [r.info.run_name.split("-")[:2] for r in seeds] == [[setups[0].split("-")[0], f"s{k}"] for k in range(3)]
    with mlflow_ui(tmp_path, tracking_uri) as ui:
        page.goto(f"{ui.url}/#/experiments/{experiment}/runs?workflowType=machine_learning")
        page.get_by_text(report.info.run_name, exact=True).wait_for(timeout=60_000)
        assert listed(page, names) == [report.info.run_name]  # the imported runs are all nested
        expand(page, report.info.run_name)
        page.get_by_text(setups[-1], exact=True).wait_for(timeout=30_000)
        assert sorted(listed(page, names)[1:]) == setups
        expand(page, setups[0])
        page.get_by_text(seeds[-1].info.run_name, exact=True).wait_for(timeout=30_000)
        shown = listed(page, names)
        assert sorted(shown[shown.index(setups[0]) + 1 :][:3]) == sorted(r.info.run_name for r in seeds)
        screenshot(page, "mlflow_foreign_report")
