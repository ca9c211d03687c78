"""Hydra's part of a job, as ``hydra.core.utils.run_job`` does it, split around a job trained in a batch.

``start`` sets the job's output dir, writes its ``.hydra`` configs and fires ``on_job_start``;
``end`` makes its ``JobReturn`` and fires ``on_job_end``; both with the job's ``HydraConfig``
set and ``hydra.job.env_set`` applied, as in ``run_job``. A job's config is its own object (the
launcher composes each), so ``HydraConfig`` and ``JobReturn.hydra_cfg`` are that config itself
(``run_job`` deep-copies its hydra node for them; ``hydra_cfg.hydra`` is the same either way), and
the YAML files are written with libyaml's emitter and OmegaConf's representation of strings (the
same text as ``OmegaConf.to_yaml``, tested).
"""

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobRuntime, JobStatus, env_override
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict, read_write
from omegaconf._utils import get_omega_conf_dumper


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


def _container(config: DictConfig | ListConfig) -> Any:
    return OmegaConf.to_container(config, resolve=False, enum_to_str=True)


def _set_hydra_config(config: DictConfig) -> None:
    """``HydraConfig.instance().set_config(config)`` without its deep copy of the hydra node: the job's config
    is its own object, so ``HydraConfig.get()`` can be its hydra node, read-only, as set_config leaves it."""
    OmegaConf.set_readonly(config.hydra, True)
    HydraConfig.instance().cfg = config


class HydraJobs:
    """The hooks of ``src.execution.batch.JobHooks`` for a launcher's composed job configs."""

    def __init__(self, hydra_context: HydraContext, task_function: TaskFunction, configs: Sequence[DictConfig]):
        self.callbacks = hydra_context.callbacks
        self.task_function = task_function
        self.configs = list(configs)
        self.started: dict[int, tuple[JobReturn, DictConfig]] = {}
        self.ended: dict[int, JobReturn] = {}

    def start(self, index: int) -> None:
        config = self.configs[index]
        output_dir = os.path.join(str(config.hydra.sweep.dir), str(config.hydra.sweep.subdir))
        with read_write(config.hydra.runtime), open_dict(config.hydra.runtime):
            config.hydra.runtime.output_dir = os.path.abspath(output_dir)
        _set_hydra_config(config)
        task_cfg = OmegaConf.masked_copy(config, [k for k in config if k != "hydra"])
        ret = JobReturn(overrides=list(config.hydra.overrides.task), cfg=task_cfg, hydra_cfg=config)
        ret.working_dir = os.getcwd()
        Path(output_dir).mkdir(parents=True, exist_ok=True)
        if config.hydra.output_subdir is not None:
            folder = Path(config.hydra.runtime.output_dir) / str(config.hydra.output_subdir)
            folder.mkdir(parents=True, exist_ok=True)
            full = _container(config)  # one traversal for the three files
            hydra_node = full.pop("hydra")
            files = {
                "config.yaml": full,
                "hydra.yaml": {"hydra": hydra_node},
                "overrides.yaml": hydra_node["overrides"]["task"],
            }
            for name, container in files.items():
                (folder / name).write_text(to_yaml(container), encoding="utf-8")
        with env_override(config.hydra.job.env_set):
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
