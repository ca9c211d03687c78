"""Compose many sweep jobs fast: once per distinct set of config-group overrides, then copy and set values.

Hydra's ``load_sweep_config`` composes every job from scratch (about 70 ms here), and a
sweeper composes each job twice (once to check it, once to launch it): two minutes for the
paper's 760 jobs. Value overrides (``key=value``) never change the defaults list, so a job is
its config-group template plus its values, with the override bookkeeping set as
``load_sweep_config`` sets it. The population launcher installs this on Hydra's config loader,
so whichever sweeper runs (basic, Optuna) gets the fast path.
"""

import copy

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from omegaconf import DictConfig, open_dict


class FastSweepComposer:
    """A drop-in ``load_sweep_config`` for one config loader; same result as Hydra's (tested)."""

    def __init__(self, config_loader) -> None:
        self.config_loader = config_loader
        self.compose = config_loader.load_sweep_config  # Hydra's own
        self.parser = OverridesParser.create(config_loader=config_loader)
        self.templates: dict[tuple, tuple[DictConfig, DictConfig]] = {}

    def _changes_defaults(self, override: Override, master: DictConfig) -> bool:
        key = override.key_or_group
        if override.is_hydra_override() or override.package is not None or key in master.hydra.runtime.choices:
            return True
        repository = getattr(self.config_loader, "repository", None)
        return repository is not None and repository.group_exists(key)

    def load_sweep_config(self, master_config: DictConfig, sweep_overrides: list[str]) -> DictConfig:
        parsed = self.parser.parse_overrides(list(sweep_overrides))
        structural = tuple(o.input_line for o in parsed if self._changes_defaults(o, master_config))
        key = (id(master_config), structural)
        if key not in self.templates:  # the master is kept with its template, so its id stays unique
            self.templates[key] = (master_config, self.compose(master_config, list(structural)))
        config = copy.deepcopy(self.templates[key][1])
        ConfigLoaderImpl._apply_overrides_to_config([o for o in parsed if o.input_line not in structural], config)
        task = [o for o in parsed if not o.is_hydra_override()]
        dirname = config.hydra.job.config.override_dirname
        with open_dict(config):
            config.hydra.overrides.task = [o.input_line for o in task]
            config.hydra.job.override_dirname = get_overrides_dirname(
                overrides=task, kv_sep=dirname.kv_sep, item_sep=dirname.item_sep, exclude_keys=dirname.exclude_keys
            )
        return config


def install(config_loader) -> None:
    """Make ``config_loader.load_sweep_config`` the fast one (once)."""
    if not isinstance(getattr(config_loader.load_sweep_config, "__self__", None), FastSweepComposer):
        config_loader.load_sweep_config = FastSweepComposer(config_loader).load_sweep_config
