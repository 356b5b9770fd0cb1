"""Experiment configs: the schema (pydantic, one model per section), loading with ``--set``
overrides, one-line errors naming the key path, and derived configs."""

from orchestrator.config.errors import ConfigError
from orchestrator.config.load import apply_override, load, load_raw, parse_override, resolved, validate
from orchestrator.config.schema import Config, UserConfig, UserPattern

__all__ = [
    "Config",
    "ConfigError",
    "UserConfig",
    "UserPattern",
    "apply_override",
    "load",
    "load_raw",
    "parse_override",
    "resolved",
    "validate",
]
