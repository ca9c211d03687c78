"""Compose many sweep jobs fast: once per distinct set of config-group overrides, then copy and set values.

Hydra's ``load_sweep_config`` composes every job from scratch (about 70 ms here), and a
sweeper composes each job twice (once to check it, once to launch it): two minutes for the
paper's 760 jobs. Value overrides (``key=value``) never change the defaults list, so a job is
its config-group template plus its values, with the override bookkeeping set as
``load_sweep_config`` sets it. A job's copy of its template is ``src.config.containers.copied``: for the paper
grid's job config 0.75 ms here, against 1.33 ms for a pickle round trip and 6.0 ms for ``copy.deepcopy``. The
population launcher installs this on Hydra's config loader, so whichever sweeper runs (basic, Optuna) gets the
fast path; and a sweeper that composes each job to check it (``BasicSweeper``) composes it for the launcher, which
takes that config rather than composing it again.
The configs composed live until the launcher's batch ends: every ``SET_ASIDE_EVERY`` of them, the objects alive
are left out of the garbage collector's passes (``src.execution.garbage_collector``), and the launcher gives them back.
"""

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from omegaconf import DictConfig, open_dict

from src.config.containers import copied
from src.execution.garbage_collector import set_aside

SET_ASIDE_EVERY = 500  # composed configs


class FastSweepComposer:
    """A drop-in ``load_sweep_config`` for one config loader; same result as Hydra's (tested)."""

    def __init__(self, config_loader) -> None:
        self.config_loader = config_loader
        self.compose = config_loader.load_sweep_config  # Hydra's own
        self.parser = OverridesParser.create(config_loader=config_loader)
        self.templates: dict[tuple, tuple[DictConfig, DictConfig]] = {}
        self.parsed: dict[str, Override] = {}  # a grid repeats each value override many times
        self.structural: dict[tuple[int, str], bool] = {}
        self.checked: dict[tuple[int, tuple[str, ...]], DictConfig] = {}  # composed by a sweeper's check, unused
        self.checks = 0  # configs composed for a sweeper's check

    def check(self, master_config: DictConfig, sweep_overrides: list[str]) -> DictConfig:
        """``load_sweep_config`` for a sweeper's check that a job composes (``Sweeper.validate_batch_is_legal``
        throws the config away): kept for the launcher's ``take``, so that each job is composed once."""
        config = self.load_sweep_config(master_config, sweep_overrides)
        self.checked[id(master_config), tuple(sweep_overrides)] = config
        self.checks += 1
        if self.checks % SET_ASIDE_EVERY == 0:
            set_aside()
        return config

    def take(self, master_config: DictConfig, sweep_overrides: list[str]) -> DictConfig:
        """The job's config: the one its check composed (handed out once), else composed now."""
        found = self.checked.pop((id(master_config), tuple(sweep_overrides)), None)
        return found if found is not None else self.load_sweep_config(master_config, sweep_overrides)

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
        task = [o for o in parsed if not o.is_hydra_override()]
        dirname = config.hydra.job.config.override_dirname
        with open_dict(config):
            config.hydra.overrides.task = [o.input_line for o in task]
            config.hydra.job.override_dirname = get_overrides_dirname(
                overrides=task, kv_sep=dirname.kv_sep, item_sep=dirname.item_sep, exclude_keys=dirname.exclude_keys
            )
        return config


def install(config_loader) -> FastSweepComposer:
    """Make ``config_loader.load_sweep_config`` the fast one (once), keeping what a sweeper's check composes for
    the launcher (``take``); the composer."""
    composer = getattr(config_loader.load_sweep_config, "__self__", None)
    if not isinstance(composer, FastSweepComposer):
        composer = FastSweepComposer(config_loader)
        config_loader.load_sweep_config = composer.check
    return composer
