"""Hydra's part of a job, as ``hydra.core.utils.run_job`` does it, split around a job trained in a batch.

``start`` sets the job's output dir, writes its ``.hydra`` configs and fires ``on_job_start``;
``end`` makes its ``JobReturn`` and fires ``on_job_end``; both with the job's ``HydraConfig``
set and ``hydra.job.env_set`` applied, as in ``run_job``. A job's config is its own object (the
launcher composes each), so ``HydraConfig`` and ``JobReturn.hydra_cfg`` are that config itself
(``run_job`` deep-copies its hydra node for them; ``hydra_cfg.hydra`` is the same either way), and
``JobReturn.cfg`` (``run_job``'s copy without the hydra node) is made when first read. The YAML files
are written with libyaml's emitter and OmegaConf's representation of strings, each entry's text kept
for the next job with an equal entry (the same text as ``OmegaConf.to_yaml``, tested).
"""

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobRuntime, JobStatus, env_override
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict, read_write
from omegaconf._utils import get_omega_conf_dumper

from src.config.containers import plain
from src.config.yaml_text import YamlCache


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
    """A ``JobReturn`` whose ``cfg`` (the job's config without its hydra node, a copy as ``run_job``'s) is made
    when first read: a sweep of thousands of jobs whose returns nobody reads keeps no second copy of each."""

    @property  # type: ignore[override]
    def cfg(self) -> Any:
        if self._cfg is None and self.hydra_cfg is not None:
            self._cfg = OmegaConf.masked_copy(self.hydra_cfg, [k for k in self.hydra_cfg if k != "hydra"])
        return self._cfg

    @cfg.setter
    def cfg(self, value: Any) -> None:
        self._cfg = value


class HydraJobs:
    """The hooks of ``src.execution.batch.JobHooks`` for a launcher's composed job configs."""

    def __init__(self, hydra_context: HydraContext, task_function: TaskFunction, configs: Sequence[DictConfig]):
        self.callbacks = hydra_context.callbacks
        self.task_function = task_function
        self.configs = list(configs)
        self.started: dict[int, tuple[JobReturn, DictConfig]] = {}
        self.ended: dict[int, JobReturn] = {}
        self.yaml = YamlCache(to_yaml)

    def start(self, index: int) -> None:
        config = self.configs[index]
        hydra = config.hydra
        output_dir = os.path.join(str(hydra.sweep.dir), str(hydra.sweep.subdir))
        runtime = hydra.runtime
        with read_write(runtime), open_dict(runtime):
            runtime.output_dir = os.path.abspath(output_dir)
        _set_hydra_config(config)
        ret = LazyJobReturn(overrides=plain(hydra.overrides.task), hydra_cfg=config)  # unresolved, as run_job's
        ret.working_dir = os.getcwd()
        Path(output_dir).mkdir(parents=True, exist_ok=True)
        subdir = hydra.output_subdir
        if subdir is not None:
            folder = Path(runtime.output_dir) / str(subdir)
            folder.mkdir(parents=True, exist_ok=True)
            full = plain(config)  # one traversal for the three files
            hydra_node = full.pop("hydra")
            files = {
                "config.yaml": self.yaml.text(full),
                "hydra.yaml": "hydra:\n" + self.yaml.entries(hydra_node, ("hydra",)),
                "overrides.yaml": to_yaml(hydra_node["overrides"]["task"]),
            }
            for name, text in files.items():
                (folder / name).write_text(text, encoding="utf-8")
        with env_override(hydra.job.env_set):
            self.callbacks.on_job_start(config=config, task_function=self.task_function)
        self.started[index] = (ret, config)

    def end(self, index: int, value: Any) -> None:
        ret, config = self.started.pop(index)
        _set_hydra_config(config)
        ret.return_value, ret.status = value, JobStatus.COMPLETED
        ret.task_name = JobRuntime.instance().get("name")
        with env_override(config.hydra.job.env_set):
            self.callbacks.on_job_end(config=config, job_return=ret)
        self.ended[index] = ret

    def returns(self) -> list[JobReturn]:
        """Every job's JobReturn, in order; raises if a job never ended."""
        missing = [i for i in range(len(self.configs)) if i not in self.ended]
        if missing:
            raise RuntimeError(f"jobs {missing} did not end")
        return [self.ended[i] for i in range(len(self.configs))]
