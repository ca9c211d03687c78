"""MLflow's UI on a large sweep's store, in headless Chromium (Debian's ``chromium``), as users open it:

    python benchmarks/mlflow_ui.py STORE.db

``mlflow ui`` on 127.0.0.1 serves the store; the page opens the experiment's runs table. Prints the seconds from
opening the page until the first screen shows the sweep run (and only it on top), until its setups show when it is
expanded, and until the first setup, expanded, has loaded all its seeds (the runs table loads 100 runs per "Load
more", at the end of the table) and shows its last seed, with the runs listed below it.
Screenshots go to ``test-output/`` (mlflow_ui_sweep.png, mlflow_ui_seeds.png).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mlflow.tracking import MlflowClient  # noqa: E402

from tests.conftest import mlflow_ui  # noqa: E402
from tests.test_browser import expand, listed, screenshot  # noqa: E402

LOADED = "() => Number((document.body.innerText.match(/([\\d,]+) matching runs/) || ['', '0'])[1].replace(/,/g, ''))"


def loaded(page) -> int:
    """The runs the table has loaded (its footer's "N matching runs")."""
    return page.evaluate(LOADED)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("store", type=Path, help="an MLflow sqlite store holding one sweep")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    uri = f"sqlite:///{args.store.resolve()}"
    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("ddqn-stability")
    (sweep,) = client.search_runs([experiment.experiment_id], "tags.run_kind = 'sweep'")
    setups = client.search_runs([experiment.experiment_id], "tags.run_kind = 'setup'", max_results=1000)
    names = [sweep.info.run_name, *(r.info.run_name for r in setups)]
    first = max(setups, key=lambda r: r.info.start_time)  # listed first under the sweep
    seeds = [
        r.info.run_name
        for r in client.search_runs(
            [experiment.experiment_id], f"tags.`mlflow.parentRunId` = '{first.info.run_id}'", max_results=50_000
        )
    ]
    print(f"store: {len(setups)} setups; the first, {first.info.run_name}, has {len(seeds)} seeds", flush=True)
    with tempfile.TemporaryDirectory() as folder, mlflow_ui(Path(folder), uri) as ui, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=shutil.which("chromium"), headless=True, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        start = time.perf_counter()
        page.goto(f"{ui.url}/#/experiments/{experiment.experiment_id}/runs?workflowType=machine_learning")
        page.get_by_text(sweep.info.run_name, exact=True).wait_for(timeout=600_000)
        shown_sweep = time.perf_counter() - start
        on_top = listed(page, names)
        expand(page, sweep.info.run_name)
        page.get_by_text(first.info.run_name, exact=True).wait_for(timeout=600_000)
        shown_setups = time.perf_counter() - start
        screenshot(page, "mlflow_ui_sweep")
        expand(page, first.info.run_name)
        prefix, last = f"{first.info.run_name}-s", max(seeds, key=lambda name: int(name.rpartition("-s")[2]))
        page.get_by_text(f"{prefix}0", exact=True).wait_for(timeout=600_000)
        needed, clicks = len(names) + len(seeds), 0  # the first setup's seeds load after the sweep and its setups
        while (count := loaded(page)) < needed:
            viewport = page.locator(".ag-body-viewport")  # the grid renders the rows in view: scroll to its end
            viewport.evaluate("e => e.scrollTop = e.scrollHeight")
            page.get_by_role("button", name="Load more").click(timeout=600_000)  # the next 100 runs
            page.wait_for_function(f"() => ({LOADED})() > {count}", timeout=600_000)
            clicks += 1
        row = page.locator(".ag-center-cols-container [role=row]").first.evaluate("r => r.offsetHeight")
        viewport.evaluate(f"e => e.scrollTop = {row} * {len(seeds) - 10}")  # the setup's last seeds, the next setup
        page.get_by_text(last, exact=True).wait_for(timeout=600_000)
        shown_seeds = time.perf_counter() - start
        below = listed(page, [last, *names])
        screenshot(page, "mlflow_ui_seeds")
        browser.close()
    print(
        f"first screen: {shown_sweep:.1f}s, listing {on_top} on top; its setups expanded: {shown_setups:.1f}s; "
        f"{first.info.run_name}'s {len(seeds)} seeds loaded after {clicks} 'Load more' ({count} runs), its last, "
        f"{last}, shown at {shown_seeds:.1f}s, above {', '.join(below[1:4])}, …"
    )


if __name__ == "__main__":
    main()
