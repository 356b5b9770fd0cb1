"""`orchestrator config CONFIG [--set ...] [--json]`: the resolved, validated config; `--list`: the shipped ones."""

from __future__ import annotations

import sys

import yaml

from haptic_coop.orchestrator.cli.common import load_config, print_json
from haptic_coop.orchestrator.config import ConfigError, shipped_configs


def command(args) -> int:
    if args.list:
        for name, path in shipped_configs().items():
            print(f"{name}\t{path}")
        return 0
    if not args.config:
        raise ConfigError("config: give a config (a path or a shipped name), or --list")
    cfg = load_config(args)
    if args.json:
        print_json(cfg)
    else:
        yaml.safe_dump(cfg, sys.stdout, sort_keys=False, allow_unicode=True)
    return 0
