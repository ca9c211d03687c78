"""Compose many sweep jobs fast: once per distinct set of config-group overrides, then copy and set values.

Hydra's ``load_sweep_config`` composes every job from scratch (about 70 ms here), which
is a minute for the paper's 760 jobs. Value overrides (``key=value``) never change the
defaults list, so a job is its group template plus its values, with the override
bookkeeping set as ``load_sweep_config`` sets it.
"""

import copy
from collections.abc import Sequence

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from omegaconf import DictConfig, open_dict


def _changes_defaults(override: Override, master: DictConfig, config_loader) -> bool:
    key = override.key_or_group
    if override.is_hydra_override() or override.package is not None or key in master.hydra.runtime.choices:
        return True
    repository = getattr(config_loader, "repository", None)
    return repository is not None and repository.group_exists(key)


_last: tuple[tuple, list[DictConfig]] | None = None  # the sweeper checks a batch, then the launcher composes it


def compose_sweep_jobs(
    config_loader, master: DictConfig, batch: Sequence[Sequence[str]], initial_job_idx: int
) -> list[DictConfig]:
    """Each job's config, equal to ``config_loader.load_sweep_config(master, overrides)`` with its job id and num."""
    global _last
    key = (id(master), tuple(tuple(overrides) for overrides in batch))
    if _last is not None and _last[0] == key:
        configs = _last[1]
        for idx, config in enumerate(configs, start=initial_job_idx):
            config.hydra.job.id, config.hydra.job.num = idx, idx
        return configs
    configs = _compose(config_loader, master, batch, initial_job_idx)
    _last = (key, configs)
    return configs


def _compose(
    config_loader, master: DictConfig, batch: Sequence[Sequence[str]], initial_job_idx: int
) -> list[DictConfig]:
    parser = OverridesParser.create(config_loader=config_loader)
    dirname = master.hydra.job.config.override_dirname
    templates: dict[tuple[str, ...], DictConfig] = {}
    configs = []
    for idx, overrides in enumerate(batch, start=initial_job_idx):
        parsed = parser.parse_overrides(list(overrides))
        structural = tuple(o.input_line for o in parsed if _changes_defaults(o, master, config_loader))
        if structural not in templates:
            templates[structural] = config_loader.load_sweep_config(master, list(structural))
        config = copy.deepcopy(templates[structural])
        values = [o for o in parsed if o.input_line not in structural]
        ConfigLoaderImpl._apply_overrides_to_config(values, config)
        task = [o for o in parsed if not o.is_hydra_override()]
        with open_dict(config):
            config.hydra.overrides.task = [o.input_line for o in task]
            config.hydra.job.override_dirname = get_overrides_dirname(
                overrides=task, kv_sep=dirname.kv_sep, item_sep=dirname.item_sep, exclude_keys=dirname.exclude_keys
            )
            config.hydra.job.id = idx
            config.hydra.job.num = idx
        configs.append(config)
    return configs
