"""``hydra/sweeper=seeds`` (``seeds=auto``): a grid's seeds in batches, until the paper's claims are decided or a cap.

The grid is Hydra's basic sweep of ``hydra.sweeper.params`` and the command's sweeps, without its ``seed`` axis:
the sweeper owns the seeds. It launches the grid at seeds 0..batch-1, looks at the paper's two claims
(``src.analysis.sequential``: repeated confidence bounds on the report's own statistics, the two claims at a
family-wise error rate ``alpha`` over every look), and launches the next batch of seeds until both claims are
decided or ``cap`` seeds ran. Every batch runs in the same sweep (the sweep callback's one sweep run), so a rerun
of the command skips the finished jobs of every batch and looks again in the same order, to the same decisions.
This module is what Hydra's plugin scan imports on every command: the analysis is imported when the sweeper is
made.
"""

import itertools
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


@dataclass
class SeedsConf:
    batch: int = 10  # seeds added at each look
    cap: int = 100  # seeds at most (a multiple of batch)
    alpha: float = 0.05  # family-wise error rate over every verdict and every look
    spending: str = "pocock"  # alpha spending over the looks: pocock, obrien_fleming or bonferroni


@dataclass
class SeedsSweeperConf:
    _target_: str = "hydra_plugins.ddqn_stability.seeds_sweeper.SeedsSweeper"
    params: dict[str, str] = field(default_factory=dict)  # the grid, as the basic sweeper's (a seed axis is dropped)
    seeds: SeedsConf = field(default_factory=SeedsConf)


ConfigStore.instance().store(group="hydra/sweeper", name="seeds", node=SeedsSweeperConf)


class SeedsSweeper(Sweeper):
    def __init__(self, params: dict[str, str] | None = None, seeds: Any = None) -> None:
        from src.analysis.sequential import Plan

        self.params = dict(params or {})
        self.plan = Plan(**dict(seeds or {}))  # a bad key fails here, before any run exists
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.launcher = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        from hydra.core.plugins import Plugins

        self.config, self.hydra_context = config, hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def margins(self) -> dict[str, float]:
        """The report's equivalence margins (``hydra.callbacks.sweep.margins``), so that the looks and the report
        agree; the defaults where the sweep callback has none."""
        from src.analysis.verdicts import MARGINS

        assert self.config is not None
        found = OmegaConf.select(self.config, "hydra.callbacks.sweep.margins")
        return MARGINS if found is None else {str(k): float(v) for k, v in found.items()}

    def grid(self, arguments: list[str]) -> list[list[str]]:
        """The cartesian product of the params and the command's overrides, as Hydra's basic sweeper makes it,
        without a seed axis; a fixed ``seed=`` is an error (the sweeper chooses the seeds)."""
        assert self.hydra_context is not None
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        overrides = parser.parse_overrides([*(f"{k}={v}" for k, v in self.params.items()), *arguments])
        axes: dict[str, list[str]] = {}
        for o in overrides:
            key = o.get_key_element()
            if o.key_or_group == "seed":
                if o.input_line in arguments:
                    raise ValueError("seeds=auto chooses the seeds: drop seed= from the command")
                continue  # the preset's seed axis (e.g. experiment=paper_grid's range(10)) gives way to the batches
            if o.is_sweep_override():
                if not o.is_discrete_sweep():
                    raise ValueError(f"hydra/sweeper=seeds sweeps lists and ranges, not {o.input_line}")
                axes[key] = [f"{key}={value}" for value in o.sweep_string_iterator()]
            else:
                axes[key] = [f"{key}={o.get_value_element_as_str()}"]
        return [list(point) for point in itertools.product(*axes.values())]

    def sweep(self, arguments: list[str]) -> list[list[JobReturn]]:
        from src.analysis.jobs import outcome_table
        from src.analysis.sequential import decide_jobs, finished

        assert self.config is not None and self.launcher is not None
        grid, plan = self.grid(arguments), self.plan
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        returns: list[list[JobReturn]] = []
        outcomes = []
        for look in range(1, plan.looks + 1):
            start = time.perf_counter()
            seeds = range(plan.seeds_at(look - 1), plan.seeds_at(look))
            batch = [[*point, f"seed={seed}"] for seed in seeds for point in grid]
            results = list(self.launcher.launch(batch, initial_job_idx=len(grid) * seeds.start))
            outcomes += [r.return_value for r in results]  # a failed job raises here, as in the basic sweeper
            returns.append(results)
            decisions = decide_jobs(outcome_table(outcomes), plan, self.margins())
            decided = [f"{d.key.split(' (')[0]}: {d.outcome}" for d in decisions if d.decided]
            log.info(
                "seeds=auto, look %d of %d at %d seeds (%.1fs): %d of %d verdicts decided%s",
                look,
                plan.looks,
                seeds.stop,
                time.perf_counter() - start,
                len(decided),
                len(decisions),
                f" ({'; '.join(decided)})" if decided else "",
            )
            if finished(decisions, seeds.stop, plan):
                break
        return returns
