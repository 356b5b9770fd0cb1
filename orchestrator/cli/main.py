"""`orchestrator` command line: run, simulate, stability, reproduce, scale, sweep.

Each subcommand lives in its own module as ``command(args) -> int``; this file only parses.
Bad input (a config key, a value, a path) ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from importlib import metadata

from orchestrator.config import ConfigError
from orchestrator.exit_status import ExitStatus


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not the usage block
        self.exit(ExitStatus.USAGE, f"{self.prog}: error: {message}\n")


def _common(p: argparse.ArgumentParser, config: bool = True) -> None:
    if config:
        p.add_argument("config", help="YAML experiment config (see configs/README.md)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a config key, e.g. --set svo.mass_kg=0.1 (repeatable)",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def package_version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" when run from a bare checkout."""
    try:
        return metadata.version("haptic-coop")
    except metadata.PackageNotFoundError:
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="orchestrator", description="Networked haptic cooperation: N peers, one shared virtual object."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("run", help="launch N peer processes over Zenoh, collect traces, compare with the model")
    _common(p)
    p.add_argument("--out", help="output folder (default: runs/<time>-<name>)")
    p.add_argument("--clock", choices=["realtime", "lockstep"], help="override the config's clock")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--remote", default="", metavar="I,J", help="peer indices started by hand elsewhere (not launched; see README)"
    )
    p.set_defaults(module="run")

    p = sub.add_parser("simulate", help="the in-process reference simulation alone")
    _common(p)
    p.add_argument("--out", help="output folder for summary.json, traces and figures")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.set_defaults(module="simulate")

    p = sub.add_parser("stability", help="stability boundary along one parameter")
    _common(p)
    p.add_argument("--vary", required=True, choices=["svo.mass_kg", "coordination.stiffness", "network.delay_ms"])
    p.add_argument("--method", default="eigen", choices=["eigen", "simulate", "distributed"])
    p.add_argument("--out", help="output folder (figures of a delay sweep)")
    p.set_defaults(module="stability")

    p = sub.add_parser("reproduce", help="the paper's Tables I-III, side by side with this model")
    _common(p, config=False)
    p.set_defaults(module="reproduce")

    p = sub.add_parser("scale", help="boundaries and real-time capacity against the number of users N")
    _common(p)
    p.add_argument("--n", default="2,3,4,8,16", help="comma-separated N values")
    p.add_argument("--schemes", default="traditional,averaged")
    p.add_argument("--distributed", action="store_true", help="also confirm with real peer processes")
    p.add_argument("--out", help="output folder for the table and figures")
    p.set_defaults(module="scale")

    p = sub.add_parser("sweep", help="stability boundaries over network.delay_ms for both schemes")
    _common(p)
    p.add_argument("--delays", default="1:20", help="delay_ms values, 'a:b' (1 ms steps) or comma-separated")
    p.add_argument("--vary", default="svo.mass_kg", choices=["svo.mass_kg", "coordination.stiffness"])
    p.add_argument("--out", help="output folder for the table and figure")
    p.set_defaults(module="sweep")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        module = importlib.import_module(f"orchestrator.cli.{args.module}")
        return int(module.command(args) or 0)
    except ConfigError as exc:
        print(f"orchestrator {args.command}: error: {exc}", file=sys.stderr)
        return ExitStatus.USAGE
    except KeyboardInterrupt:
        print(f"orchestrator {args.command}: interrupted", file=sys.stderr)
        return ExitStatus.INTERRUPTED
    except BrokenPipeError:  # `orchestrator … | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitStatus.OK


if __name__ == "__main__":
    sys.exit(main())
