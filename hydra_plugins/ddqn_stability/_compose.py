"""Compose many sweep jobs fast: once per distinct set of config-group overrides, then copy and set values.

Hydra's ``load_sweep_config`` composes every job from scratch (about 70 ms here), and a
sweeper composes each job twice (once to check it, once to launch it): two minutes for the
paper's 760 jobs. Value overrides (``key=value``) never change the defaults list, so a job is
its config-group template plus its values, with the override bookkeeping set as
``load_sweep_config`` sets it. A job's copy of its template is ``src.config.containers.copied``: for the paper
grid's job config 0.75 ms here, against 1.33 ms for a pickle round trip and 6.0 ms for ``copy.deepcopy``. The
population launcher installs this on Hydra's config loader, so whichever sweeper runs (basic, Optuna) gets the
fast path. Jobs that differ only in their seed are one setup: a sweeper's check composes a setup once and
sets each other seed on it, and the launcher composes each setup once (``src.execution.batch.SetupJobs``).
"""

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from omegaconf import DictConfig, open_dict

from src.config.containers import copied
from src.execution.batch import seed_override, without_seed


class FastSweepComposer:
    """A drop-in ``load_sweep_config`` for one config loader; same result as Hydra's (tested)."""

    def __init__(self, config_loader) -> None:
        self.config_loader = config_loader
        self.compose = config_loader.load_sweep_config  # Hydra's own
        self.parser = OverridesParser.create(config_loader=config_loader)
        self.templates: dict[tuple, tuple[DictConfig, DictConfig]] = {}
        self.parsed: dict[str, Override] = {}  # a grid repeats each value override many times
        self.structural: dict[tuple[int, str], bool] = {}
        self.probes: dict[tuple, DictConfig] = {}  # a setup's config, checked: its other seeds are set on it

    def check(self, master_config: DictConfig, sweep_overrides: list[str]) -> DictConfig:
        """``load_sweep_config`` for a sweeper's check that a job composes (``Sweeper.validate_batch_is_legal``
        throws the config away). A job that differs from one checked before only in its plain ``seed=N`` is
        checked by setting that seed on the earlier one's config (which composing it would do, after the same
        steps); the launcher composes each setup once, when it launches."""
        setup = (id(master_config), without_seed(sweep_overrides))
        seed = seed_override(sweep_overrides)
        probe = self.probes.get(setup) if seed is not None else None
        if probe is not None:
            ConfigLoaderImpl._apply_overrides_to_config([self._parse(f"seed={seed}", master_config)[0]], probe)
            return probe
        config = self.load_sweep_config(master_config, sweep_overrides)
        if seed is not None:
            self.probes[setup] = copied(config)
        return config

    def take(self, master_config: DictConfig, sweep_overrides: list[str]) -> DictConfig:
        """The job's config, composed."""
        return self.load_sweep_config(master_config, sweep_overrides)

    def override_dirname(self, config: DictConfig, sweep_overrides: list[str]) -> str:
        """``hydra.job.override_dirname`` of a job of ``config``'s sweep with these overrides."""
        task = [o for o in (self._parse(line, config)[0] for line in sweep_overrides) if not o.is_hydra_override()]
        dirname = config.hydra.job.config.override_dirname
        return get_overrides_dirname(
            overrides=task, kv_sep=dirname.kv_sep, item_sep=dirname.item_sep, exclude_keys=dirname.exclude_keys
        )

    def _changes_defaults(self, override: Override, master: DictConfig) -> bool:
        key = override.key_or_group
        if override.is_hydra_override() or override.package is not None or key in master.hydra.runtime.choices:
            return True
        repository = getattr(self.config_loader, "repository", None)
        return repository is not None and repository.group_exists(key)

    def _parse(self, line: str, master: DictConfig) -> tuple[Override, bool]:
        if line not in self.parsed:
            (self.parsed[line],) = self.parser.parse_overrides([line])
        override = self.parsed[line]
        if (id(master), line) not in self.structural:
            self.structural[id(master), line] = self._changes_defaults(override, master)
        return override, self.structural[id(master), line]

    def load_sweep_config(self, master_config: DictConfig, sweep_overrides: list[str]) -> DictConfig:
        parsed_lines = [self._parse(line, master_config) for line in sweep_overrides]
        parsed = [override for override, _ in parsed_lines]
        structural = tuple(o.input_line for o, changes in parsed_lines if changes)
        key = (id(master_config), structural)
        if key not in self.templates:  # the master is kept with its template, so its id stays unique
            self.templates[key] = (master_config, self.compose(master_config, list(structural)))
        config = copied(self.templates[key][1])
        ConfigLoaderImpl._apply_overrides_to_config([o for o in parsed if o.input_line not in structural], config)
        with open_dict(config):
            config.hydra.overrides.task = [o.input_line for o in parsed if not o.is_hydra_override()]
            config.hydra.job.override_dirname = self.override_dirname(master_config, sweep_overrides)
        return config


def install(config_loader) -> FastSweepComposer:
    """Make ``config_loader.load_sweep_config`` the fast one (once), checking each setup once for a sweeper's
    check; the composer."""
    composer = getattr(config_loader.load_sweep_config, "__self__", None)
    if not isinstance(composer, FastSweepComposer):
        composer = FastSweepComposer(config_loader)
        config_loader.load_sweep_config = composer.check
    return composer
