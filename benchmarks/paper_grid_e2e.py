"""The paper's grid end to end, ``python -m src.train -m experiment=paper_grid 'seed=range(N)'`` (76 N jobs, a fresh
MLflow store), on this checkout and, with ``--against REF``, on commit REF (a temporary git worktree) in the same
run, the two alternating; and Hydra's basic launcher on a slice of the grid. Checks that every job's run holds its
50 per-episode returns and that every job has its output dir.

    python benchmarks/paper_grid_e2e.py [--seeds 10,100,1000] [--against REF] [--repeat 2]
        [--against-max-seeds 100] [--slice-seeds 2] [--keep-store DIR]

Prints one line per run: wall time; CPU time of the command and its worker processes, and of the driver alone; the
driver's peak memory (its own maximum resident set, workers excluded); two digests of its results, curves/analysis
(every job run's metric histories; the setup runs' metrics and the report's setup.csv and report.md); and the
breakdown from the command's log lines (start-up: imports, master config, fresh store and sweep run; compose: the
sweeper's and the launcher's job configs; plan: checks, hashes and finished jobs; open runs; train and record, of
which the driver's recording and job ends; the driver's CPU from planning to the report; the report; exit). Then
per N the best wall of each checkout, whether their results are identical, and how wall time, the driver's CPU per
job and memory grow with N.
"""

from __future__ import annotations

import argparse
import hashlib
import re
import shutil
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.checkouts import ROOT, checkout, measured_run  # noqa: E402
from src.tracking.connection import client_for  # noqa: E402
from src.tracking.run_schema import RunKind, Tag  # noqa: E402
from src.tracking.sqlstore import finished_runs_by_tag, metric_curves  # noqa: E402

JOBS_PER_SEED = 19 * 4


def stamp(line: str) -> float:
    """A log line's time in seconds since the epoch (the log writes local time)."""
    found = re.search(r"\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d+)\]", line)
    return time.mktime(time.strptime(found[1], "%Y-%m-%d %H:%M:%S")) + int(found[2]) / 1000


def check(store: Path, jobs: int, episodes: int) -> str:
    """What the sweep left: finished job runs with all their per-episode returns, and job output dirs."""
    client = client_for(f"sqlite:///{store / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("ddqn-stability").experiment_id
    found = finished_runs_by_tag(client, experiment, {Tag.KIND: RunKind.JOB}, Tag.CONFIG_HASH, [])  # one query
    runs = [run_id for run_id, _ in found.values()]
    curves = metric_curves(client, runs, "episode_return")
    complete = sum(len(points) == episodes for points in curves.values())
    dirs = len(list((store / "multirun").glob("*/.hydra/config.yaml")))
    if not (len(runs) == complete == dirs == jobs):
        raise SystemExit(f"incomplete sweep: {len(runs)} finished runs, {complete} full curves, {dirs} job dirs")
    return f"runs={len(runs)} curves={complete}x{episodes} job_dirs={dirs}"


def results_digest(store: Path) -> str:
    """Two digests, ``curves/report``: every job run's metric histories (by run name, key and step, values to the
    bit: what training gave), and everything the analysis made of them (the setup runs' metrics, the report's
    setups.csv and report.md), so that a checkout whose report has changed can still show the same curves."""
    connection = sqlite3.connect(store / "mlflow.db")
    rows = connection.execute(
        "SELECT t.value = 'job', r.name, m.key, m.step, m.value, m.is_nan FROM metrics m "
        "JOIN runs r ON r.run_uuid = m.run_uuid JOIN tags t ON t.run_uuid = r.run_uuid AND t.key = 'run_kind' "
        "WHERE r.name NOT LIKE 'sweep-%' ORDER BY r.name, m.key, m.step"
    )
    curves, analysis = hashlib.sha1(), hashlib.sha1()
    for job, name, key, step, value, is_nan in rows:
        (curves if job else analysis).update(f"{name} {key} {step} {float(value).hex()} {is_nan}\n".encode())
    connection.close()
    report = next(store.glob("multirun/report"))
    for name in ("setups.csv", "report.md"):
        analysis.update((report / name).read_bytes())
    return f"{curves.hexdigest()[:12]}/{analysis.hexdigest()[:12]}"


def breakdown(log: str, started: float, ended: float) -> dict[str, float]:
    """Seconds per phase, from the command's log lines and its start and end (seconds since the epoch)."""
    lines = [line for line in log.splitlines() if line.startswith("[")]
    sweep = stamp(next(line for line in lines if "] sweep " in line))
    launch = stamp(next(line for line in lines if "Launching" in line))
    done_line = next(line for line in lines if "opening runs" in line)
    total, opening, training, recording, jobs_cpu = (  # the driver's CPU: not logged by older commits (nan)
        float(x or "nan")
        for x in re.search(
            r"in ([\d.]+)s: opening runs ([\d.]+)s, .* ([\d.]+)s \(recording and job ends ([\d.]+)s\)"
            r"(?:; the driver's CPU from planning on ([\d.]+)s)?",
            done_line,
        ).groups()
    )
    report_line = next(line for line in lines if "report of sweep" in line)
    report = float(re.search(r"jobs in ([\d.]+)s ->", report_line).group(1))
    done = stamp(done_line)
    return {
        "startup": sweep - started,
        "compose": launch - sweep,
        "plan": done - total - launch,
        "open_runs": opening,
        "train_record": training,
        "recording": recording,
        "driver_jobs_cpu": jobs_cpu,
        "report": report,
        "other": stamp(report_line) - report - done,
        "exit": ended - stamp(report_line),
    }


def measure(ref: str | None, root: Path, seeds: int, overrides: tuple[str, ...] = (), keep: Path | None = None) -> dict:
    """One run of the grid with ``seeds`` seeds from ``root`` (and more ``overrides``): wall, CPU, driver peak
    memory, breakdown. ``keep``: a folder to move the run's MLflow store (``mlflow.db``) to."""
    with tempfile.TemporaryDirectory() as folder:
        started = time.time()
        run = measured_run(root, ["-m", "experiment=paper_grid", f"seed=range({seeds})", *overrides], Path(folder))
        ended = time.time()
        checked = check(Path(folder), JOBS_PER_SEED * seeds, 50)
        digest = results_digest(Path(folder))
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
            shutil.move(Path(folder) / "mlflow.db", keep / "mlflow.db")
    return {
        "name": ref or "this checkout",
        "seeds": seeds,
        "wall": run.wall,
        "cpu": run.cpu,
        "peak_mb": run.peak_mb,
        "driver_cpu": run.driver_cpu,
        "checked": checked,
        "results": digest,
        "phases": breakdown(run.output, started, ended),
    }


def show(result: dict) -> None:
    phases = " ".join(f"{name}={seconds:.1f}s" for name, seconds in result["phases"].items())
    print(
        f"{result['name']:<16} seeds={result['seeds']} jobs={JOBS_PER_SEED * result['seeds']} "
        f"wall={result['wall']:.1f}s cpu={result['cpu']:.1f}s driver_cpu={result['driver_cpu']:.1f}s "
        f"driver_peak={result['peak_mb']:.0f}MB "
        f"{result['checked']} results={result['results']} {phases}",
        flush=True,
    )


def jobs_cpu(run: dict, smaller: dict | None = None) -> float:
    """The driver's CPU seconds per job from planning to the report (start-up, composing and the report left
    out), from its log line; with ``smaller``, per job that ``run`` has beyond it."""
    if smaller is None:
        return run["phases"]["driver_jobs_cpu"] / (JOBS_PER_SEED * run["seeds"])
    extra = run["phases"]["driver_jobs_cpu"] - smaller["phases"]["driver_jobs_cpu"]
    return extra / (JOBS_PER_SEED * (run["seeds"] - smaller["seeds"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="10", help="comma-separated numbers of seeds, e.g. 10,100,1000")
    parser.add_argument("--against", help="a git ref to measure in the same run, e.g. the main this change left")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each checkout per N, alternating")
    parser.add_argument("--against-max-seeds", type=int, default=100, help="measure REF only up to this N")
    parser.add_argument("--slice-seeds", type=int, default=2, help="basic launcher on a slice (0: skip)")
    parser.add_argument("--keep-store", type=Path, help="move the largest N's store to this folder's mlflow.db")
    args = parser.parse_args()
    seeds = [int(n) for n in args.seeds.split(",")]
    results: list[dict] = []
    with checkout(args.against) as baseline:
        for n in seeds:
            refs = [args.against] if args.against and n <= args.against_max_seeds else []
            for _ in range(args.repeat):
                for ref in [*refs, None]:
                    keep = args.keep_store if ref is None and n == max(seeds) else None
                    results.append(measure(ref, baseline if ref else ROOT, n, keep=keep))
                    show(results[-1])
    for n in seeds:
        best = {r["name"]: r for r in sorted(results, key=lambda r: -r["wall"]) if r["seeds"] == n}
        line = " ".join(f"{name}: best wall {r['wall']:.1f}s peak {r['peak_mb']:.0f}MB" for name, r in best.items())
        if args.against in best:
            line += f"; speed-up {best[args.against]['wall'] / best['this checkout']['wall']:.2f}x"
            found = [r["results"].split("/") for r in results if r["seeds"] == n]
            curves, report = (len({d[k] for d in found}) == 1 for k in (0, 1))
            line += f"; curves {'identical' if curves else 'DIFFERENT'}"
            line += f", analysis {'identical' if report else 'different'}"
        print(f"seeds={n} {line}")
    mine = {r["seeds"]: r for r in sorted(results, key=lambda r: -r["wall"]) if r["name"] == "this checkout"}
    for small, large in zip(sorted(mine)[:-1], sorted(mine)[1:], strict=True):
        a, b = mine[small], mine[large]
        print(
            f"growth {small}->{large} seeds ({large / small:.0f}x jobs): wall {b['wall'] / a['wall']:.2f}x "
            f"({(b['wall'] - a['wall']) / (JOBS_PER_SEED * (large - small)) * 1e3:.2f} ms per extra job), "
            f"driver CPU {(b['driver_cpu'] - a['driver_cpu']) / (JOBS_PER_SEED * (large - small)) * 1e3:.2f} ms "
            f"per extra job ({jobs_cpu(b, a) * 1e3:.2f} ms from planning to the report; at {large} seeds "
            f"{jobs_cpu(b) * 1e3:.2f} ms per job), "
            f"driver peak {b['peak_mb'] / a['peak_mb']:.2f}x "
            f"({(b['peak_mb'] - a['peak_mb']) / (JOBS_PER_SEED * (large - small)) * 1e3:.0f} kB per extra job)"
        )
    if args.slice_seeds:
        slice_jobs = 2 * 2 * args.slice_seeds
        with tempfile.TemporaryDirectory() as folder:
            slice_args = ["-m", "hydra/launcher=basic", "replay.capacity=450,500", "agent.batch_size=10,150",
                          f"seed=range({args.slice_seeds})", "mlflow.log_curve_png=false"]  # fmt: skip
            wall = measured_run(ROOT, slice_args, Path(folder)).wall
        estimate = 760 * wall / slice_jobs
        print(f"basic launcher   jobs={slice_jobs} wall={wall:.1f}s per_job={wall / slice_jobs:.2f}s "
              f"estimate for 760 jobs={estimate:.0f}s")  # fmt: skip


if __name__ == "__main__":
    main()
