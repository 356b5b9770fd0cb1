"""Configs for the API: load one (a file, a shipped name, a dict or another config) with overrides.

Overrides are validated exactly as the command line's ``--set``: ``{"svo.mass_kg": 0.1}`` and
``["svo.mass_kg=0.1"]`` give the same config, and a bad key or value the same one-line
:class:`ConfigError` (``svo.mass_kg: must be > 0, got -1``).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, Mapping, Sequence, Union

from haptic_coop.orchestrator.config import ConfigError, load_raw, resolved, validate
from haptic_coop.orchestrator.config.load import apply_override, find_config, key_parts, set_value
from haptic_coop.orchestrator.config.schema import Config

ConfigSource = Union[Config, Mapping[str, Any], str, "os.PathLike[str]"]
Overrides = Union[Mapping[str, Any], Sequence[str]]

__all__ = ["ConfigSource", "Overrides", "config_dict", "load_config", "plain"]


def plain(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python numbers and lists (``np.arange`` values
    validate like the numbers a YAML file holds); mappings and sequences converted inside."""
    if hasattr(value, "tolist") and type(value).__module__ == "numpy":
        return value.tolist()
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def load_config(source: ConfigSource, overrides: Overrides = ()) -> Config:
    """A validated config.

    Parameters
    ----------
    source : str, os.PathLike, Config or Mapping
        A YAML file, a shipped config by name (``"three_users_avg"``, ``"three_users_avg.yaml"``),
        a config to derive from, or a raw config mapping (as a YAML file holds it).
    overrides : Mapping[str, Any] or Sequence[str]
        Key paths and values applied in order before validation, as ``--set`` applies them:
        ``{"svo.mass_kg": 0.1, "users": {"count": 8}, "users[1].force_n": -7}`` or
        ``["svo.mass_kg=0.1", "users={count: 8}"]`` (each value read as YAML).

    Returns
    -------
    Config
        The validated config (pydantic): ``cfg.svo.mass_kg`` [kg], ``cfg.users`` expanded, every
        default filled in. ``cfg.model_dump(mode="json")`` is what ``orchestrator config --json`` prints.

    Raises
    ------
    ConfigError
        One line naming the key path and what is wrong with its value.
    """
    base_dir = None
    if isinstance(source, Config):
        raw: dict = resolved(source)
    elif isinstance(source, Mapping):
        raw = plain(copy.deepcopy(dict(source)))
    elif isinstance(source, (str, os.PathLike)):
        path = Path(source)
        raw = load_raw(path)
        base_dir = find_config(path).resolve().parent
    else:
        raise ConfigError(
            f"config: a path, a shipped config's name, a Config or a mapping, got {type(source).__name__}"
        )
    if isinstance(overrides, (str, bytes)):
        raise ConfigError(f"overrides: a mapping {{key: value}} or a list of 'key=value' strings, got {overrides!r}")
    if isinstance(overrides, Mapping):
        for key, value in overrides.items():
            set_value(raw, str(key), key_parts(str(key), f"overrides[{key!r}]"), plain(copy.deepcopy(value)))
    else:
        for text in overrides:
            apply_override(raw, str(text))
    return validate(raw, base_dir=base_dir)


def config_dict(config: ConfigSource) -> dict:
    """The resolved config dict (the form every analysis and the run engine take) of any ``source``
    :func:`load_config` accepts."""
    if isinstance(config, Config):
        return resolved(config)
    return resolved(load_config(config))
