"""Experiment configs: the schema (pydantic, one model per section), loading with ``--set``
overrides, one-line errors naming the key path, and derived configs."""

from haptic_coop.orchestrator.config.errors import ConfigError
from haptic_coop.orchestrator.config.load import (
    apply_override,
    find_config,
    load,
    load_raw,
    parse_override,
    resolved,
    shipped_configs,
    validate,
)
from haptic_coop.orchestrator.config.schema import Config, UserConfig, UserPattern
from haptic_coop.orchestrator.config.variant import variant

__all__ = [
    "Config",
    "ConfigError",
    "UserConfig",
    "UserPattern",
    "apply_override",
    "find_config",
    "load",
    "load_raw",
    "parse_override",
    "resolved",
    "shipped_configs",
    "validate",
    "variant",
]
