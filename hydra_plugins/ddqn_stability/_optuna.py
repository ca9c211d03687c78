"""The study behind ``hydra/sweeper=optuna`` (``optuna_sweeper.py``): Optuna 5 over ``hydra.sweeper.params``.

Every trial trains ``seeds_per_trial`` seeds; several trials are asked at once so that the
population launcher trains them together. A trial's objective is computed from its seeds'
curves, which reach it in memory with their `JobReturn`s. Search space syntax is Hydra's: ``choice(a,b)``,
``range(start,stop,step)``, ``interval(low,high)``, ``tag(log, interval(low,high))``.
"""

import logging
import math
import threading
import uuid
import warnings
from pathlib import Path
from typing import Any

import optuna
import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, RangeSweep
from hydra.core.utils import JobStatus
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

from hydra_plugins.ddqn_stability import _confirm
from hydra_plugins.ddqn_stability._study_storage import StudyStorage
from src.analysis.sequential import Decision
from src.analysis.study import (
    METRIC,
    PruningPlan,
    from_target,
    healthy_metrics,
    make_pruner,
    scalar_objective,
)
from src.execution.progress import Progress
from src.sweep import sweep_of
from src.tracking.connection import search_all, store_uri
from src.tracking.provenance import base_tags
from src.tracking.retries import retry
from src.tracking.run_schema import RunKind, Tag, runs_filter
from src.tracking.runs import Record, Tracker, summary_metrics
from src.tracking.sqlstore import NewRun
from src.tracking.sweep_runs import Sweep, end_dead_drivers, sweep_in

log = logging.getLogger(__name__)


def distribution(sweep: Any) -> optuna.distributions.BaseDistribution:
    """An Optuna distribution for a parsed Hydra sweep value."""
    if isinstance(sweep, ChoiceSweep):
        return optuna.distributions.CategoricalDistribution([_hydra_value(v) for v in sweep.list])
    if isinstance(sweep, RangeSweep):
        values = list(sweep.range())
        if all(isinstance(v, int) for v in values):
            return optuna.distributions.IntDistribution(values[0], values[-1], step=sweep.step)
        return optuna.distributions.CategoricalDistribution(values)
    if isinstance(sweep, IntervalSweep):
        log_scale = "log" in sweep.tags
        if isinstance(sweep.start, int) and isinstance(sweep.end, int):
            return optuna.distributions.IntDistribution(sweep.start, sweep.end, log=log_scale)
        return optuna.distributions.FloatDistribution(float(sweep.start), float(sweep.end), log=log_scale)
    raise ValueError(f"unsupported search space value {sweep!r}: use choice, range or interval")


def _hydra_value(value: Any) -> Any:
    """Optuna categories must be primitives: lists become their Hydra override text, e.g. [16,16]."""
    if isinstance(value, list):
        return "[" + ",".join(str(_hydra_value(v)) for v in value) + "]"
    return value


def _pruned(job_returns: Any) -> bool:
    if isinstance(job_returns, Exception) or any(r.status != JobStatus.COMPLETED for r in job_returns):
        return False
    return any(r.return_value.pruned for r in job_returns)


def _plain(node: Any) -> dict:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else dict(node)


def worker_seed_offset(run_id: str, others: int) -> int:
    """A worker's sampler seed offset: 0 for a study's first worker (it saw no other), else one drawn from its sweep
    run's id (a random UUID), so that workers started together never share a seed, as they would by their count
    (two workers that tag at once each see the other)."""
    return 0 if others == 0 else 1 + int(run_id, 16) % 2**31


def make_sampler(config: dict, seed_offset: int, space: dict) -> optuna.samplers.BaseSampler:
    """A sampler from its ``_target_`` config; its ``seed`` offset by the worker's ``seed_offset``, and the
    grid sampler's ``search_space`` filled in from the search space (choice and range params only)."""
    config = dict(config)
    if config.get("seed") is not None:
        config["seed"] += seed_offset
    if config.get("_target_") == "optuna.samplers.GridSampler" and "search_space" not in config:
        config["search_space"] = {key: grid_values(key, d) for key, d in space.items()}
    return from_target(config, "hydra.sweeper.sampler")


def grid_values(key: str, dist: optuna.distributions.BaseDistribution) -> list:
    if isinstance(dist, optuna.distributions.CategoricalDistribution):
        return list(dist.choices)
    if isinstance(dist, optuna.distributions.IntDistribution) and not dist.log:
        return list(range(dist.low, dist.high + 1, dist.step))
    raise ValueError(f"the grid sampler needs choice or range params; {key} is {dist}")


class OptunaStudySweeper:
    """The implementation behind ``hydra/sweeper=optuna``."""

    def __init__(self, settings: Any) -> None:  # an optuna_sweeper.OptunaSweeperConf
        self.settings = settings
        self.completed = self.pruned = self.failed = 0  # this worker's trials
        self.exhausted = False  # the sampler ended the study (a finished grid)
        self.storage: str = settings.storage or f"sqlite:///{Path.cwd() / 'mlruns' / 'optuna.db'}"
        if not settings.storage:  # sqlite makes the file, not its folder (absent where MLflow tracks elsewhere)
            (Path.cwd() / "mlruns").mkdir(exist_ok=True)
        self.config: DictConfig | None = None
        self.launcher = None
        self.stale = _StaleTrials()
        self.arguments: list[str] = []  # the overrides every trial of this command has
        self.worker = uuid.uuid4().hex  # tells this worker's trials apart (``_confirm.confirms``)
        if settings.confirm.enabled:  # bad values fail here, before any run exists
            _confirm.check(settings)

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        from hydra.core.plugins import Plugins

        self.config, self.hydra_context = config, hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )
        prunes = self.settings.mode == "scalar" and not str(self.settings.pruner.get("_target_")).endswith("NopPruner")
        if prunes and not hasattr(self.launcher, "pruning"):
            raise ValueError(
                "hydra.sweeper.pruner stops a trial's seeds while they train, which the population launcher does "
                "(hydra/launcher=population); with another launcher, add hydra/sweeper/pruner=none"
            )

    def _study(self, seed_offset: int, space: dict[str, optuna.distributions.BaseDistribution]) -> optuna.Study:
        """The study, loaded if it exists. On a database storage, trials send heartbeats: a trial whose worker
        died is failed once its heartbeat is ``grace_period`` s old, and retried (``RetryFailedTrialCallback``)."""
        s = self.settings
        storage: Any = self.storage
        self.database: StudyStorage | None = None  # a database storage: heartbeats, and calls that wait out restarts
        if "://" in self.storage and not self.storage.startswith(("redis", "file")):
            with warnings.catch_warnings():  # heartbeats are experimental in Optuna 5
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                requeue = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=s.retries)
                storage = self.database = StudyStorage(
                    self.storage,
                    heartbeat_interval=s.heartbeat_interval,
                    grace_period=s.grace_period,
                    heartbeat_stale_trial_callback=self.stale.noting(requeue),
                )
        if s.mode not in ("scalar", "multi"):
            raise ValueError(f"hydra.sweeper.mode must be scalar or multi, got {s.mode!r}")
        sampler = make_sampler(_plain(s.sampler), seed_offset, space)
        directions = list(s.directions.values()) if s.mode == "multi" else ["maximize"]
        # Optuna prunes single-objective studies only.
        pruner = make_pruner(_plain(s.pruner)) if s.mode == "scalar" else optuna.pruners.NopPruner()
        return optuna.create_study(
            study_name=s.study_name,
            storage=storage,
            sampler=sampler,
            pruner=pruner,
            directions=directions,
            load_if_exists=True,
        )

    def sweep(self, arguments: list[str]) -> Any:
        assert self.config is not None and self.launcher is not None
        s = self.settings
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        space = {
            o.key_or_group: distribution(o.value())
            for o in parser.parse_overrides([f"{k}={v}" for k, v in s.params.items()])
        }
        # Sweeps on the command line join the search space (replacing params of the same key), as in Hydra's
        # Optuna sweeper; the other overrides hold for every trial, and take their keys out of the space.
        overrides = parser.parse_overrides(arguments)
        space |= {o.key_or_group: distribution(o.value()) for o in overrides if o.is_sweep_override()}
        fixed = [o for o in overrides if not o.is_sweep_override()]
        space = {key: d for key, d in space.items() if key not in {o.key_or_group for o in fixed}}
        arguments = self.arguments = [o.input_line for o in fixed]
        tracker = Tracker(store_uri(self.config.mlflow), self.config.mlflow.experiment)
        sweep = sweep_in(sweep_of(self.hydra_context.callbacks), tracker.experiment_id)
        offset = self._seed_offset(tracker, sweep)
        study = self._study(offset, space)
        log.info("study %s: sampler %s, seed offset %d", s.study_name, type(study.sampler).__name__, offset)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        job_idx, asked = 0, 0
        with tracker.ending_open_runs(), Progress(s.n_trials, "trials", log, every=0) as progress:
            while asked < s.n_trials and not self.exhausted:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    warnings.filterwarnings("ignore", message="Heartbeat of storage")  # _Heartbeats beats for ask
                    optuna.storages.fail_stale_trials(study)  # a dead worker's trials: failed, queued again
                    asking = range(min(s.trials_per_batch, s.n_trials - asked))
                    trials = [_ask(study, space, self.database) for _ in asking]
                self.stale.end_runs(tracker, s.grace_period, s.study_name)
                asked += len(trials)
                with _Heartbeats(self.database, trials, s.heartbeat_interval):
                    job_idx = self._run_batch(study, trials, arguments, tracker, sweep, job_idx)
                counts = {"complete": self.completed, "pruned": self.pruned, "failed": self.failed}
                progress.update(len(trials), counts | self._best(study))
            confirmed, comparison = None, None
            if s.confirm.enabled:
                confirmation = _confirm.Confirmation(self, tracker, sweep)
                confirmed, comparison = confirmation.run(study, arguments, job_idx), confirmation.comparison
        self._summarize(study, tracker, sweep, confirmed, comparison)
        if self.completed == 0 and self.failed > 0:
            raise RuntimeError(
                f"every trial of this worker failed ({self.failed} of study {s.study_name!r}); see the log above"
            )
        return study

    def _seed_offset(self, tracker: Tracker, sweep: Sweep | None) -> int:
        """This worker's sampler seed offset (``seed_offset``). A worker tags its sweep run with the study before it
        looks at the study's other workers, so of any two the later one to tag sees the earlier: at most one
        worker of a study ever sees only itself, and it keeps the seed as given."""
        if sweep is None:
            return 0
        study = {Tag.STUDY_NAME: self.settings.study_name, Tag.STUDY_STORAGE: self.storage}
        tracker.set_tags(sweep.run_id, study)
        workers = search_all(
            tracker.client, tracker.experiment_id, runs_filter(RunKind.SWEEP, study_name=self.settings.study_name)
        )
        return worker_seed_offset(sweep.run_id, others=len({r.info.run_id for r in workers} - {sweep.run_id}))

    def _trial_run(self, sweep: Sweep | None, trial: optuna.Trial) -> NewRun:
        tags = base_tags(RunKind.TRIAL, trial_number=str(trial.number), study_name=self.settings.study_name)
        if sweep is not None:
            tags |= sweep.child_tags()
        return NewRun(f"trial-{trial.number}", tags, {k: str(v) for k, v in trial.params.items()})

    def _run_batch(self, study, trials, arguments, tracker: Tracker, sweep: Sweep | None, job_idx: int) -> int:
        runs = tracker.open([self._trial_run(sweep, t) for t in trials])
        for trial, run_id in zip(trials, runs, strict=True):
            trial.set_user_attr("mlflow_run_id", run_id)
        jobs = {
            t.number: [
                [
                    *arguments,
                    *(f"{k}={v}" for k, v in t.params.items()),
                    f"seed={seed}",
                    f"mlflow.parent_run_id={run_id}",
                ]
                for seed in range(self.settings.seeds_per_trial)
            ]
            for t, run_id in zip(trials, runs, strict=True)
        }
        results: dict[int, Any] = {}
        s = self.settings
        if s.mode == "scalar" and not isinstance(study.pruner, optuna.pruners.NopPruner):
            self.launcher.pruning = PruningPlan(
                self.storage,
                s.study_name,
                _plain(s.pruner),
                s.prune_every,
                dict(s.weights),
                {run_id: t._trial_id for t, run_id in zip(trials, runs, strict=True)},
            )
        try:
            returns = self.launcher.launch([j for t in trials for j in jobs[t.number]], initial_job_idx=job_idx)
            k = self.settings.seeds_per_trial
            for n, t in enumerate(trials):
                results[t.number] = returns[n * k : (n + 1) * k]
        except Exception as error:  # one bad trial fails the whole population: run the trials one by one
            log.warning("batch of %d trials failed (%s); running them one by one", len(trials), error)
            for t in trials:
                try:
                    results[t.number] = self.launcher.launch(jobs[t.number], initial_job_idx=job_idx)
                except Exception as trial_error:
                    results[t.number] = trial_error
        finally:
            self.launcher.pruning = None
        for t, run_id in zip(trials, runs, strict=True):
            if _pruned(results[t.number]):
                self.pruned += 1
                self._tell(study, t, state=optuna.trial.TrialState.PRUNED)
                log.info("trial %d pruned", t.number)
                tracker.kill([run_id], pruned="true")
                continue
            outcome = self._objective(results[t.number])
            if outcome is None:
                self.failed += 1
                self._tell(study, t, state=optuna.trial.TrialState.FAIL)
                reason = results[t.number] if isinstance(results[t.number], Exception) else "a NaN objective"
                log.info("trial %d failed: %s", t.number, reason)
                tracker.fail([run_id])
            elif self._tell(study, t, outcome[0]):
                self.completed += 1
                tracker.finish({run_id: Record(metrics=self._values(*outcome))})
            else:
                log.warning(
                    "trial %d was failed by another worker while this one could not reach the study (its "
                    "heartbeat lapsed): its result is dropped, and the study runs its retried copy",
                    t.number,
                )
                tracker.kill([run_id], **{Tag.END_REASON: "failed as stale by another worker"})
        return job_idx + sum(len(j) for j in jobs.values())

    def _best(self, study: optuna.Study) -> dict[str, Any]:
        """The study's best objective so far (scalar mode), for the progress line."""
        if self.settings.mode != "scalar":
            return {}
        try:
            return {"best": round(study.best_value, 4)}
        except ValueError:  # no complete trial yet
            return {}

    def _tell(self, study: optuna.Study, trial: optuna.Trial, values: Any = None, state: Any = None) -> bool:
        """``study.tell``, once: a tell retried after its reply was lost finds its own outcome stored. Returns False if
        another worker had failed the trial as stale meanwhile (its retried copy runs). A sampler that ends the study
        (the grid sampler, once its grid is done) calls ``study.stop``, which raises outside ``optimize``: the trial is
        stored all the same, and no more are asked."""
        seeds = list(range(self.settings.seeds_per_trial))
        told = {"worker": self.worker, "seeds": seeds, "arguments": self.arguments}
        state = optuna.trial.TrialState.COMPLETE if state is None else state
        try:
            trial.set_user_attr(_confirm.TOLD, told)
            study.tell(trial, values, state=state)
        except (ValueError, optuna.exceptions.UpdateFinishedTrialError) as error:  # ended by this tell, or another
            (stored,) = [t for t in study.get_trials(deepcopy=False) if t.number == trial.number]
            if stored.state == optuna.trial.TrialState.FAIL and state != stored.state:
                return False
            ours = stored.state == state and (values is None or stored.values == list(values))
            if not ours:
                raise RuntimeError(
                    f"trial {trial.number} holds another outcome ({stored.state.name}, "
                    f"{stored.values}) than this worker's ({state.name}, {values})"
                ) from error
        except RuntimeError as error:
            if "Study.stop" not in str(error):
                raise
            self.exhausted = True
        return True

    def _objective(self, job_returns: Any) -> tuple[list[float], dict[str, float]] | None:
        """The trial's objective value(s) and setup metrics from its seeds' outcomes; None if it failed. Diverged
        seeds are left out of the metrics, and the objective(s) scaled by the share of seeds that did not diverge
        (all diverged: the trial fails)."""
        if isinstance(job_returns, Exception) or any(r.status != JobStatus.COMPLETED for r in job_returns):
            return None
        outcomes = [r.return_value for r in job_returns]
        cfg = job_returns[0].cfg
        diverged = [bool(o.summary.get("diverged_at_episode")) for o in outcomes]
        healthy = healthy_metrics([o.episode_return for o in outcomes], diverged, cfg.env.r_min, cfg.env.r_max)
        if healthy is None:
            return None
        share, values = healthy
        values["n_diverged"] = float(sum(diverged))
        s = self.settings
        if s.mode == "multi":
            out = [share * values.get(METRIC[name], math.nan) for name in s.directions]
        else:
            out = [share * scalar_objective(values, s.weights)]
        return None if any(not math.isfinite(v) for v in out) else (out, values)

    def _values(self, values: list[float], metrics_of_setup: dict[str, float]) -> list:
        names = list(self.settings.directions) if self.settings.mode == "multi" else ["objective"]
        return summary_metrics(dict(zip(names, values, strict=True)) | metrics_of_setup)

    def _summarize(
        self,
        study: optuna.Study,
        tracker: Tracker,
        sweep: Sweep | None,
        confirmed: list[_confirm.Confirmed] | None,
        comparison: Decision | None = None,
    ) -> None:
        """Best params as a reusable experiment config (the confirmed winner's, after a confirmation), the
        confirmation table (with ``confirm.seeds=auto``, the ``comparison`` of the winner against the runner-up),
        the Pareto front, and Optuna's plots."""
        folder = Path(str(self.config.hydra.sweep.dir)) / "optuna"
        (folder / "conf" / "experiment").mkdir(parents=True, exist_ok=True)
        complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        if not complete:
            log.warning("study %s has no complete trial", study.study_name)
            return
        best = study.best_trials if self.settings.mode == "multi" else [study.best_trial]
        if self.settings.mode == "multi":
            front = [{"trial": t.number, "values": list(t.values), "params": t.params} for t in best]
            (folder / "pareto_front.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(front)))
            log.info("Pareto front of study %s: trials %s", study.study_name, [t.number for t in best])
        chosen = max(best, key=lambda t: sum(t.values))
        lines = [f"Best trial {chosen.number} of Optuna study {study.study_name!r}, values {list(chosen.values)}."]
        if confirmed:
            _confirm.write_table(confirmed, folder / "confirmation.csv", comparison)
            lines = self._confirmation_lines(study, chosen, confirmed)
            if comparison is not None:
                line = _confirm.comparison_line(comparison, len(confirmed[0].seeds))
                lines.insert(-1, f"Sequential (confirm.seeds=auto): {line}.")
            confirmed_best = _confirm.winner(confirmed)
            chosen = chosen if confirmed_best is None else study.trials[confirmed_best.trial]
        nested: dict = {}
        for key, value in chosen.params.items():
            node = nested
            *parents, leaf = key.split(".")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = yaml.safe_load(value) if isinstance(value, str) and value.startswith("[") else value
        name = f"{self.settings.study_name}_best"
        run = f"python -m src.train hydra.searchpath=[file://{folder / 'conf'}] experiment={name}"
        header = "".join(f"# {line}\n" for line in ["@package _global_", *lines, run])
        path = folder / "conf" / "experiment" / f"{name}.yaml"
        path.write_text(header + OmegaConf.to_yaml(OmegaConf.create(nested)))
        log.info("best params of study %s (trial %d) -> %s", study.study_name, chosen.number, path)
        self._plots(study, folder)
        if sweep is not None:
            tracker.log_artifacts(sweep.run_id, str(folder), "optuna")

    def _confirmation_lines(
        self, study: optuna.Study, best: optuna.trial.FrozenTrial, confirmed: list[_confirm.Confirmed]
    ) -> list[str]:
        """The best-params file's header after a confirmation: which trial won the study, which won confirmation."""
        c, seeds = _confirm.winner(confirmed), confirmed[0].seeds
        top = "the mean objective" if self.settings.mode == "multi" else "the objective"
        lines = [
            f"Optuna study {study.study_name!r}: its top {len(confirmed)} trials trained again on {len(seeds)} fresh "
            f"seeds ({seeds[0]}-{seeds[-1]}, none of the study's); {top} there with its 95 % CI over those seeds",
            "(Student's t; a jackknife where it weights experiment stability: src.analysis.study.objective_ci):",
            *(
                f"  trial {r.trial}: study {r.study_value:.4f} (rank {r.study_rank}), fresh seeds {r.fresh_value:.4f} "
                f"[{r.fresh_ci_low:.4f}, {r.fresh_ci_high:.4f}]"
                for r in confirmed
            ),
            f"Study winner: trial {best.number} (study {_confirm.trial_score(best):.4f}).",
        ]
        if c is None:
            return [*lines, "Confirmed winner: none (every fresh seed diverged): these are the study winner's params."]
        return [*lines, f"Confirmed winner: trial {c.trial} (best on the fresh seeds): these are its params."]

    def _plots(self, study: optuna.Study, folder: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from optuna.visualization import matplotlib as ov

        multi = self.settings.mode == "multi"
        names = list(self.settings.directions) if multi else ["objective"]
        plots: dict[str, Any] = {}
        for k, name in enumerate(names):
            target = (lambda t, k=k: t.values[k]) if multi else None
            plots[f"history_{name}"] = lambda target=target, name=name: ov.plot_optimization_history(
                study, target=target, target_name=name
            )
            plots[f"importances_{name}"] = lambda target=target, name=name: ov.plot_param_importances(
                study, target=target, target_name=name
            )
        if multi and len(names) in (2, 3):
            plots["pareto_front"] = lambda: ov.plot_pareto_front(study, target_names=names)
        for filename, make in plots.items():
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                    ax = make()
                figure = ax.figure if hasattr(ax, "figure") else ax[0].figure
                figure.savefig(folder / f"{filename}.png", dpi=100, bbox_inches="tight")
                plt.close(figure)
            except (ValueError, RuntimeError) as error:  # e.g. importances need 2 complete trials
                log.info("no %s plot: %s", filename, error)


def _ask(
    study: optuna.Study,
    space: dict[str, optuna.distributions.BaseDistribution],
    storage: "StudyStorage | None",
) -> optuna.Trial:
    """``study.ask(space)``, made once on a database: the ask carries a key of its own (``StudyStorage``), so that
    asked again after a lost reply it finds the trial its first attempt made. Each step (the trial, then each param)
    waits out a database restart, so that a restart midway leaves no trial half made."""
    if storage is not None:
        storage.ask_key = uuid.uuid4().hex
    try:
        trial = study.ask()
    finally:
        if storage is not None:
            storage.ask_key = None
    for name, d in space.items():
        if isinstance(d, optuna.distributions.FloatDistribution):
            trial.suggest_float(name, d.low, d.high, step=d.step, log=d.log)
        elif isinstance(d, optuna.distributions.IntDistribution):
            trial.suggest_int(name, d.low, d.high, step=d.step, log=d.log)
        else:
            trial.suggest_categorical(name, d.choices)
    return trial


class _StaleTrials:
    """The trials this worker failed as stale (their worker died, even by SIGKILL): their MLflow runs, and the
    dead worker's sweep run with everything it left RUNNING, end FAILED with the reason (``end_reason``)."""

    def __init__(self) -> None:
        self.found: list[optuna.trial.FrozenTrial] = []

    def noting(self, callback: Any) -> Any:
        """Optuna's stale-trial callback, noting each trial before it calls ``callback`` (which queues it again)."""

        def note(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
            self.found.append(trial)
            callback(study, trial)

        return note

    def end_runs(self, tracker: Tracker, grace_period: int, study_name: str) -> None:
        """End the runs of the trials found stale, and the sweep runs (with all they left RUNNING) of the study's
        workers that died, found by their lease (``end_dead_drivers``): one killed before it opened its trials' runs
        too."""
        found, self.found = self.found, []
        for trial in found:
            run_id = trial.user_attrs.get("mlflow_run_id")
            if run_id is None:  # its worker died before it opened the trial's run
                continue
            parent = retry(tracker.client.get_run, run_id).data.tags.get(Tag.PARENT)
            reason = f"trial {trial.number}: no heartbeat from its worker for {grace_period} s (it died); retried"
            ended = tracker.end_abandoned([run_id, *([parent] if parent else [])], reason)
            log.warning("trial %d's worker died: %d runs it left RUNNING ended FAILED", trial.number, len(ended))
        left = end_dead_drivers(tracker, runs_filter(RunKind.SWEEP, study_name=study_name))
        if left:
            log.warning("a worker of study %s died: %d runs it left RUNNING ended FAILED", study_name, len(left))


class _Heartbeats:
    """While its block runs, a thread records a heartbeat for each trial every ``interval`` seconds
    (Optuna's ``optimize`` does this for its own trials; ask-and-tell leaves it to the caller)."""

    def __init__(self, storage: optuna.storages.RDBStorage | None, trials: list, interval: int) -> None:
        self.storage, self.trials, self.interval = storage, trials, interval
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._beat, daemon=True)

    def _beat(self) -> None:
        if self.storage is None:  # a storage without heartbeats
            return
        while True:
            for trial in self.trials:
                self.storage.record_heartbeat(trial._trial_id)
            if self.stop.wait(self.interval):
                return

    def __enter__(self) -> "_Heartbeats":
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()
