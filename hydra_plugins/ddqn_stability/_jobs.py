"""Hydra's part of a job, as ``hydra.core.utils.run_job`` does it, split around a job trained in a batch.

The launcher hands over setups (``src.execution.batch.SetupJobs``: jobs that differ only in their seed, one
composed config each). ``start`` makes the job's output dir, writes its ``.hydra`` configs and fires
``on_job_start``; ``end`` makes its ``JobReturn`` and fires ``on_job_end``, with ``hydra.job.env_set`` applied, as
in ``run_job``. A job's own config (its setup's, with its seed, job number, overrides and output dir) is made only
where something reads it: its ``JobReturn``'s ``hydra_cfg`` and ``cfg`` when first read, and the callbacks'
``config`` where a callback does not declare ``reads_job_config = False`` (the sweep callback reads only the job's
return; while a callback's config is made, ``HydraConfig`` is set to it, as in ``run_job``).

The ``.hydra`` files are OmegaConf's YAML of the job's config. They are written from texts made once per setup
with placeholders for what differs between its jobs (the seed and the job number, wherever they appear), filled
per job; the setup's first job's files are made in full too and must equal its filled ones, else every job of the
setup is written in full. Full texts use libyaml's emitter and OmegaConf's representation of strings, each entry's
text kept for the next job with an equal entry (the same text as ``OmegaConf.to_yaml``, tested).
"""

import functools
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobRuntime, JobStatus, env_override
from hydra.experimental.callback import Callback
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict, read_write
from omegaconf._utils import get_omega_conf_dumper

from src.config.containers import copied, plain
from src.config.yaml_text import YamlCache
from src.execution.batch import SetupJobs

SEED_MARK, NUM_MARK = 7305916428150647093, 6829104735561093  # placeholders: digits that no config holds


def _fast_dumper() -> type:
    """OmegaConf's YAML dumper (a private helper of OmegaConf's) on libyaml's C emitter where it exists."""
    dumper = get_omega_conf_dumper()
    fast = type("FastOmegaConfDumper", (getattr(yaml, "CDumper", yaml.Dumper),), {})
    fast.yaml_representers = dumper.yaml_representers
    return fast


_DUMPER = _fast_dumper()


def to_yaml(container: Any) -> str:
    """``OmegaConf.to_yaml`` of a config given as ``OmegaConf.to_container(config, resolve=False)``, faster."""
    return yaml.dump(container, default_flow_style=False, allow_unicode=True, sort_keys=False, Dumper=_DUMPER)


def _set_hydra_config(config: DictConfig) -> None:
    """``HydraConfig.instance().set_config(config)`` without its deep copy of the hydra node: the job's config
    is its own object, so ``HydraConfig.get()`` can be its hydra node, read-only, as set_config leaves it (setting
    a flag clears the flag caches of the whole node, so it is set only where it is not yet)."""
    if not OmegaConf.is_readonly(config.hydra):
        OmegaConf.set_readonly(config.hydra, True)
    HydraConfig.instance().cfg = config


class LazyJobReturn(JobReturn):
    """A ``JobReturn`` whose ``hydra_cfg`` (the job's config, from ``make``) and ``cfg`` (that config without its
    hydra node, a copy as ``run_job``'s) are made when first read: a sweep of thousands of jobs whose returns
    nobody reads keeps no config of each."""

    make: Callable[[], DictConfig] | None = None

    @property  # type: ignore[override]
    def hydra_cfg(self) -> Any:
        if self._hydra_cfg is None and self.make is not None:
            self._hydra_cfg = self.make()
        return self._hydra_cfg

    @hydra_cfg.setter
    def hydra_cfg(self, value: Any) -> None:
        self._hydra_cfg = value

    @property  # type: ignore[override]
    def cfg(self) -> Any:
        if self._cfg is None and self.hydra_cfg is not None:
            self._cfg = OmegaConf.masked_copy(self.hydra_cfg, [k for k in self.hydra_cfg if k != "hydra"])
        return self._cfg

    @cfg.setter
    def cfg(self, value: Any) -> None:
        self._cfg = value


def _reads_job_config(callback: Callback) -> bool:
    """Whether a callback may read a job's ``config``: it has a job hook and does not say otherwise."""
    hooks = ("on_job_start", "on_job_end")
    own = any(getattr(type(callback), hook, None) is not getattr(Callback, hook) for hook in hooks)
    return own and getattr(callback, "reads_job_config", True)


class JobConfigs:
    """The configs and ``.hydra`` files of a setup's jobs (``SetupJobs``), job ``k`` being its k-th; ``first_num``
    is the Hydra job number of the launcher's first job."""

    def __init__(self, setup: SetupJobs, first_num: int, override_dirname: Callable[[DictConfig, list[str]], str]):
        self.setup, self.first_num, self.override_dirname = setup, first_num, override_dirname
        hydra = setup.config.hydra
        self.output_subdir = None if hydra.output_subdir is None else str(hydra.output_subdir)
        self.env_set = plain(hydra.job.env_set, resolve=True)
        self.yaml = YamlCache(to_yaml)
        self.templates: dict[str, str] | None = None  # made with the first job's files ({}: none, write in full)

    def config(self, k: int, marked: bool = False) -> DictConfig:
        """Job k's config: its setup's with its seed, job number, overrides and output dir (``marked``: the
        placeholders for the seed and the job number)."""
        setup = self.setup
        seed = SEED_MARK if marked else setup.seeds[k]
        num = NUM_MARK if marked else setup.indices[k] + self.first_num
        overrides = [f"seed={seed}" if marked and o.startswith("seed=") else o for o in setup.overrides[k]]
        config = copied(setup.config)
        hydra = config.hydra
        with read_write(config), open_dict(config):
            if marked or k > 0:
                config.seed = seed
            hydra.job.id, hydra.job.num = num, num
            hydra.overrides.task = overrides
            hydra.job.override_dirname = self.override_dirname(setup.config, overrides)
            hydra.runtime.output_dir = os.path.abspath(os.path.join(str(hydra.sweep.dir), str(hydra.sweep.subdir)))
        return config

    def files(self, k: int) -> dict[str, str]:
        """Job k's output dir (``output_dir``) and the texts of its ``.hydra`` files, by name."""
        if self.templates is None:
            exact = self._texts(self.config(0))
            marked = self._texts(self.config(0, marked=True))
            self.templates = marked if self._fill(marked, 0) == exact else {}
        return self._fill(self.templates, k) if self.templates else self._texts(self.config(k))

    def _fill(self, texts: dict[str, str], k: int) -> dict[str, str]:
        seed, num = str(self.setup.seeds[k]), str(self.setup.indices[k] + self.first_num)
        return {name: text.replace(str(SEED_MARK), seed).replace(str(NUM_MARK), num) for name, text in texts.items()}

    def _texts(self, config: DictConfig) -> dict[str, str]:
        full = plain(config)  # one traversal for the three files
        hydra_node = full.pop("hydra")
        return {
            "output_dir": hydra_node["runtime"]["output_dir"],
            "config.yaml": self.yaml.text(full),
            "hydra.yaml": "hydra:\n" + self.yaml.entries(hydra_node, ("hydra",)),
            "overrides.yaml": to_yaml(hydra_node["overrides"]["task"]),
        }


class HydraJobs:
    """The hooks of ``src.execution.batch.JobHooks`` for a launcher's setups; a job's index is its position in
    the launcher's batch."""

    def __init__(
        self,
        hydra_context: HydraContext,
        task_function: TaskFunction,
        setups: Sequence[SetupJobs],
        first_num: int,
        override_dirname: Callable[[DictConfig, list[str]], str],
    ):
        self.callbacks = hydra_context.callbacks
        self.task_function = task_function
        self.configs_read = any(_reads_job_config(c) for c in self.callbacks.callbacks)
        self.jobs: dict[int, tuple[JobConfigs, int]] = {}
        for setup in setups:
            configs = JobConfigs(setup, first_num, override_dirname)
            self.jobs |= {index: (configs, k) for k, index in enumerate(setup.indices)}
        self.started: dict[int, tuple[LazyJobReturn, DictConfig | None]] = {}
        self.ended: dict[int, JobReturn] = {}

    def start(self, index: int) -> None:
        configs, k = self.jobs[index]
        files = configs.files(k)
        output_dir = files.pop("output_dir")
        Path(output_dir).mkdir(parents=True, exist_ok=True)
        if configs.output_subdir is not None:
            folder = Path(output_dir) / configs.output_subdir
            folder.mkdir(parents=True, exist_ok=True)
            for name, text in files.items():
                (folder / name).write_text(text, encoding="utf-8")
        config = configs.config(k) if self.configs_read else None
        ret = LazyJobReturn(overrides=list(configs.setup.overrides[k]), hydra_cfg=config)  # unresolved, as run_job's
        ret.make = functools.partial(configs.config, k)
        ret.working_dir = os.getcwd()
        if config is not None:
            _set_hydra_config(config)
        with env_override(configs.env_set):
            self.callbacks.on_job_start(
                config=configs.setup.config if config is None else config, task_function=self.task_function
            )
        self.started[index] = (ret, config)

    def end(self, index: int, value: Any) -> None:
        ret, config = self.started.pop(index)
        configs, _ = self.jobs[index]
        if config is not None:
            _set_hydra_config(config)
        ret.return_value, ret.status = value, JobStatus.COMPLETED
        ret.task_name = JobRuntime.instance().get("name")
        with env_override(configs.env_set):
            self.callbacks.on_job_end(config=configs.setup.config if config is None else config, job_return=ret)
        self.ended[index] = ret

    def returns(self) -> list[JobReturn]:
        """Every job's JobReturn, in order; raises if a job never ended."""
        missing = [i for i in sorted(self.jobs) if i not in self.ended]
        if missing:
            raise RuntimeError(f"jobs {missing} did not end")
        return [self.ended[i] for i in sorted(self.jobs)]
