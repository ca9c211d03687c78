"""The driver: plan a sweep's setups, open their runs, execute the populations' parts on a backend, and record
each result as it arrives (one MLflow run per job, opened before it trains and ended when its result arrives)."""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Sequence
from contextlib import ExitStack

import numpy as np
import yaml
from mlflow.entities import Metric

from src.analysis import metrics
from src.analysis.study import PruningPlan, TrialMonitor
from src.config.yaml_text import YamlCache
from src.engine.spec import AgentResult
from src.execution.backends import Backend
from src.execution.batch import JobHooks, JobOutcome, SetupJobs
from src.execution.execute import Part
from src.execution.job_runs import job_runs, seed_order, setup_runs
from src.execution.plan import Job, parts, plan_jobs, populations
from src.execution.progress import Progress
from src.tracking.run_schema import Tag
from src.tracking.runs import Record, Tracker
from src.tracking.sqlstore import metric_curves
from src.tracking.sweep_runs import Sweep, sweep_in

log = logging.getLogger(__name__)
CURVE_METRICS = ("episode_return", "episode_length", "loss", "mean_max_q", "grad_steps")
CONFIG_YAML = YamlCache(functools.partial(yaml.dump, Dumper=yaml.CSafeDumper, sort_keys=False))  # a run's config.yaml


def summarize(job: Job, result: AgentResult) -> dict[str, float]:
    """The run's paper metrics (eqs. 4-6 and Appendix A, on the returns clipped to the env's bounds), its mean
    return, how many episodes' returns lay outside the bounds, and the episode it diverged in (0: never)."""
    returns, bounds = result.episode_return, (job.resolved["env"]["r_min"], job.resolved["env"]["r_max"])
    clipped, outside = metrics.clip_to_bounds(returns, *bounds)
    if outside:
        log.warning("%d episodes' returns outside env.r_min, env.r_max = %s: clipped for the metrics", outside, bounds)
    diverged = metrics.diverged_episode(result.loss, result.mean_max_q)
    if diverged:
        log.warning("seed %s diverged in episode %d (a non-finite loss or Q-value)", job.agent.seed, diverged)
    return {
        "convergence_stability": metrics.convergence_stability(clipped, *bounds),
        "learnings": metrics.learnings(clipped, *bounds),
        "mean_return": float(returns.mean()),
        "episodes_out_of_bounds": float(outside),
        "diverged_at_episode": float(diverged),
    }


def job_record(job: Job, result: AgentResult, summary: dict[str, float]) -> Record:
    """Per-episode curves (step = episode, 1-based) and the summary (step 0); config, figure and the agent's final
    network (``src.agents``) as artifacts."""
    record = Record()  # a pruned trial's agent stops early: its curves end in NaN, which is not logged
    exploration = "temperature" if job.resolved["exploration"]["kind"] == "boltzmann" else "epsilon"
    record.curves = {name: getattr(result, name) for name in CURVE_METRICS} | {exploration: result.exploration}
    record.metrics = [Metric(name, float(value), record.logged_at, 0) for name, value in summary.items()]
    record.tags = {Tag.DIVERGED: "true"} if summary.get("diverged_at_episode") else {}
    artifacts = record.artifacts
    artifacts["config.yaml"] = CONFIG_YAML.text(job.resolved)
    if job.resolved["mlflow"]["log_agent"] and result.weights:
        from src.agents import AGENT_ARTIFACT, save_agent  # torch is imported only when an agent is saved

        artifacts[AGENT_ARTIFACT] = functools.partial(save_agent, result.weights)
    if job.resolved["mlflow"]["log_curve_png"] and summary:
        from src.analysis.figures import learning_curve

        title = ", ".join(f"{k} = {v:.4f}" for k, v in summary.items())
        artifacts["learning_curve.png"] = functools.partial(learning_curve, result.episode_return, title=title)
    return record


def train_jobs(
    setups: Sequence[SetupJobs],
    hooks: JobHooks,
    backend: Backend,
    population_size: int = 0,
    sweep: Sweep | None = None,
    pruning: PruningPlan | None = None,
) -> None:
    """Plan every job (an invalid config stops here, before any run exists); end at once the jobs ``sweep`` has
    finished; open the sweep's setup runs of the other jobs (or reopen them), then a run for each of these jobs,
    a child of its setup's; execute every population's parts on the backend (``pruning``: stopping the seeds of
    the trials its pruner prunes) and record each result as it arrives; then end the setup runs (the sweep's
    report fills in their metrics). On an interrupt or an error, the runs still open end KILLED or FAILED.
    Jobs tracked to another experiment than the sweep's are in no sweep."""
    driver_cpu = time.process_time()  # this process's CPU, its threads' included; not the workers'
    jobs = plan_jobs(setups)
    trackers = {store: Tracker(*store) for store in dict.fromkeys(job.store for job in jobs)}
    in_sweep = {tracker: sweep_in(sweep, tracker.experiment_id) for tracker in trackers.values()}
    todo = [
        job
        for store, tracker in trackers.items()
        for job in _skip_finished([j for j in jobs if j.store == store], tracker, in_sweep[tracker], hooks)
    ]
    if not todo:
        return
    start = time.perf_counter()
    by_index = {job.index: job for job in todo}
    progress = Progress(len(todo), "jobs", log)
    training = 0  # agents started and not yet finished
    recording = 0.0
    with ExitStack() as stack:
        run_ids: dict[int, str] = {}
        setups_held: dict[Tracker, list[str]] = {}  # the setup runs each tracker keeps RUNNING while they train
        for store, tracker in trackers.items():
            stack.enter_context(tracker.ending_open_runs())
            mine = seed_order([job for job in todo if job.store == store])
            joined = in_sweep[tracker]
            setups = joined.open_setups(tracker, setup_runs(mine, joined)) if joined is not None else {}
            setups_held[tracker] = [run_id for run_id in setups.values() if run_id in tracker.open_runs]
            run_ids |= dict(zip((j.index for j in mine), tracker.open(job_runs(mine, joined, setups)), strict=True))
            if joined is not None:  # the sweep run, then its setups in grid order (or trials), above their jobs
                trials = dict.fromkeys(job.trial_run for job in mine if job.trial_run is not None)
                tracker.list_first([joined.run_id, *setups.values(), *trials])
        opened = time.perf_counter()

        def starting(part: Part) -> None:
            nonlocal training
            for index in part.keys:
                hooks.start(index)
            training += len(part.keys)
            progress.update(counts={"agents training": training})

        def record(arrived: list[tuple[int, AgentResult]]) -> None:
            nonlocal recording, training
            begin = time.perf_counter()
            outcomes = {}
            for index, result in arrived:
                job, run_id = by_index[index], run_ids[index]
                pruned = bool(np.isnan(result.episode_return).any())  # stopped early: its trial was pruned
                summary = {} if pruned else summarize(job, result)
                outcomes[index] = JobOutcome(run_id, job.params, result.episode_return, summary, pruned)
                if pruned:
                    trackers[job.store].kill([run_id], pruned="true")
            for store, tracker in trackers.items():
                tracker.finish(
                    {
                        run_ids[i]: job_record(by_index[i], result, outcomes[i].summary)
                        for i, result in arrived
                        if by_index[i].store == store and not outcomes[i].pruned
                    }
                )
            for index, outcome in outcomes.items():
                hooks.end(index, outcome)
            training -= len(outcomes)
            progress.update(len(outcomes), {"agents training": training})
            recording += time.perf_counter() - begin

        planned = parts(populations(todo, population_size), backend.workers)
        with progress:
            backend.run([_part(p, pruning) for p in planned], record, starting)
        for tracker, held in setups_held.items():
            tracker.finish({run_id: Record() for run_id in held})
    log.info(
        "%d jobs in %d parts in %.1fs: opening runs %.1fs, then job starts, training and recording %.1fs "
        "(recording and job ends %.1fs); the driver's CPU from planning on %.1fs",
        len(todo),
        len(planned),
        time.perf_counter() - start,
        opened - start,
        time.perf_counter() - opened,
        recording,
        time.process_time() - driver_cpu,
    )


def _part(jobs: list[Job], pruning: PruningPlan | None) -> Part:
    trial_of = [job.trial_run for job in jobs]
    stop_early = None
    if pruning is not None and any(t in pruning.trials for t in trial_of):
        env = jobs[0].resolved["env"]
        stop_early = TrialMonitor(pruning, trial_of, env["r_min"], env["r_max"])
    return Part(jobs[0].shared, [j.agent for j in jobs], [j.index for j in jobs], stop_early)


def _skip_finished(jobs: list[Job], tracker: Tracker, sweep: Sweep | None, hooks: JobHooks) -> list[Job]:
    """The jobs to train: those without a FINISHED run in ``sweep``. A finished one ends at once, with the
    outcome of its logged run."""
    if sweep is None:
        return jobs
    logged = sweep.finished_jobs(tracker.client)
    skipped = [job for job in jobs if job.config_hash in logged]
    if skipped:
        todo = len(jobs) - len(skipped)
        log.info("sweep %s: %d jobs already finished, %d to train", sweep.sweep_id, len(skipped), todo)
        curves = metric_curves(tracker.client, [logged[j.config_hash][0] for j in skipped], "episode_return")
        for job in skipped:
            run_id, summary = logged[job.config_hash]
            hooks.start(job.index)
            hooks.end(job.index, JobOutcome(run_id, job.params, curves[run_id], summary))
    return [job for job in jobs if job.config_hash not in logged]
