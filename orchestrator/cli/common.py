"""Helpers every subcommand shares: loading the config with overrides, JSON output."""

from __future__ import annotations

import json
import sys
from typing import Any

from orchestrator.config import ConfigError, load, resolved
from orchestrator.report.jsonable import jsonable


def load_config(args, **extra_overrides: Any) -> dict:
    """The resolved config dict of ``args.config`` with ``--set`` overrides (and extra key=value pairs)."""
    overrides = list(args.overrides) + [f"{k}={json.dumps(v)}" for k, v in extra_overrides.items() if v is not None]
    return resolved(load(args.config, overrides))


def print_json(data: Any) -> None:
    json.dump(data, sys.stdout, indent=2, default=jsonable)
    sys.stdout.write("\n")


__all__ = ["ConfigError", "load_config", "print_json"]
