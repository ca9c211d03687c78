"""The config layer: the structured-config schema (``schema``) and the check that turns a composed config into
the engine's specs (``check``). Importing it registers the schema with Hydra."""

from src.config.check import ConfigError, agent_spec, network_spec, shared_spec, validate
from src.config.schema import register

register()

__all__ = ["ConfigError", "agent_spec", "network_spec", "shared_spec", "validate"]
