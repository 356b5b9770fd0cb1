"""`orchestrator` command line: run, simulate, stability, reproduce, scale, sweep.

Each subcommand lives in its own module as ``command(args) -> int``; this file only parses.
Bad input (a config key, a value, a path) ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from importlib import metadata

from haptic_coop.orchestrator.exit_status import ExitStatus

NOTHING_DONE = "interrupted before anything ran: nothing was collected or written"

try:  # numpy, scipy, pydantic: a Ctrl-C while they load is one line, not a traceback
    from haptic_coop.orchestrator.analysis.stability import METHODS, VARIABLES
    from haptic_coop.orchestrator.config import ConfigError
    from haptic_coop.orchestrator.engine.executors import check_jobs
    from haptic_coop.orchestrator.report.health import DEFAULT_MAX_MISS_RATE
    from haptic_coop.peer.model.params import CLOCKS
    from haptic_coop.peer.model.schemes import BUILT_IN
except KeyboardInterrupt:
    sys.stderr.write(f"orchestrator: {NOTHING_DONE}\n")
    raise SystemExit(ExitStatus.INTERRUPTED) from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not the usage block
        self.exit(ExitStatus.USAGE, f"{self.prog}: error: {message}\n")


def _common(p: argparse.ArgumentParser, config: bool = True, overrides: bool = True) -> None:
    if config:
        p.add_argument("config", help="YAML experiment config: a path, or a shipped one by name (three_users_avg.yaml)")
    if overrides:
        p.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="KEY.PATH=VALUE",
            help="override a config key, e.g. --set svo.mass_kg=0.1 (repeatable, applied in order)",
        )
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout (no table, no progress)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors (files are still written)")


def package_version() -> str:
    """The installed distribution's version (pyproject.toml), or "unknown" when run from a bare checkout."""
    try:
        return metadata.version("haptic-coop")
    except metadata.PackageNotFoundError:
        return "unknown"


def _jobs(text: str) -> int:
    try:
        return check_jobs(int(text))
    except (ValueError, ConfigError):
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    """Every command and option, with its help text."""
    parser = _Parser(
        prog="orchestrator", description="Networked haptic cooperation: N peers, one shared virtual object."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_run(sub)
    _add_simulate(sub)
    _add_stability(sub)
    _add_reproduce(sub)
    _add_scale(sub)
    _add_sweep(sub)
    _add_config(sub)
    _add_device(sub)
    _add_plot(sub)
    _add_compare(sub)
    return parser


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="launch N peer processes over Zenoh, collect traces, compare with the model")
    _common(p)
    p.add_argument("--out", help="output folder (default: runs/<time>-<name>)")
    p.add_argument("--clock", choices=CLOCKS, help="override the config's clock")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--remote", default="", metavar="I,J", help="peer indices started by hand elsewhere (not launched; see README)"
    )
    p.add_argument(
        "--max-miss-rate",
        type=float,
        default=DEFAULT_MAX_MISS_RATE,
        metavar="FRACTION",
        help="a realtime run whose missed deadlines or late messages exceed this share is 'degraded' "
        f"(default {DEFAULT_MAX_MISS_RATE:g})",
    )
    p.add_argument("--strict", action="store_true", help="a degraded run exits with status 4")
    p.add_argument(
        "--allow-unstable",
        action="store_true",
        help="run a config the exact analysis finds unstable (refused otherwise, exit 2): to watch it diverge",
    )
    p.add_argument(
        "--no-live",
        action="store_true",
        help="on a terminal, show the progress line only, not the live table of positions and Δ",
    )
    p.set_defaults(module="run")


def _add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="the in-process reference simulation alone")
    _common(p)
    p.add_argument("--out", help="output folder for summary.json, traces and figures (default: runs/<time>-<name>)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.set_defaults(module="simulate")


def _add_stability(sub) -> None:
    p = sub.add_parser("stability", help="stability boundary along one parameter")
    _common(p)
    p.add_argument(
        "--vary",
        required=True,
        choices=[*VARIABLES, "network.delay_ms"],
        help="the parameter searched: the SVO mass m_O, the coordination stiffness K_T, the device coupler K_VC, "
        "or the delay",
    )
    p.add_argument(
        "--method",
        default="eigen",
        choices=[*METHODS, "distributed"],
        help="eigen: exact, from the state matrix; simulate: the reference simulation's divergence "
        "detector; distributed: lockstep runs of real peers",
    )
    p.set_defaults(module="stability")


def _add_reproduce(sub) -> None:
    p = sub.add_parser("reproduce", help="the paper's Tables I-III, side by side with this model")
    _common(p, config=False, overrides=False)
    p.add_argument("--figures", metavar="DIR", help="also write the paper's Figs 4-7 (this model's runs) into DIR")
    p.set_defaults(module="reproduce")


def _add_scale(sub) -> None:
    p = sub.add_parser("scale", help="boundaries and real-time capacity against the number of users N")
    _common(p)
    p.add_argument("--n", default="2,3,4,8,16", help="the numbers of users: comma-separated, or a:b (inclusive)")
    p.add_argument(
        "--schemes",
        default=None,
        help="comma-separated coordination schemes (default: every built-in and installed one)",
    )
    p.add_argument("--distributed", action="store_true", help="also confirm with real peer processes")
    p.add_argument("--out", help="output folder for the table and figures")
    p.set_defaults(module="scale")


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="any config keys over a grid (--vary KEY=SPEC); or boundaries against delay")
    _common(p)
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=SPEC",
        help=f"a config key and its values: a list (1,2,5; {','.join(BUILT_IN)}) or start:stop:step "
        "(inclusive); repeat for a grid. Without '=' (svo.mass_kg or coordination.stiffness): the earlier "
        "form, the boundary along it against --delays",
    )
    p.add_argument(
        "--method",
        default="eigen",
        choices=["eigen", "simulate", "lockstep"],
        help="per grid point: the exact verdict, the reference simulation, or a lockstep run of real peers",
    )
    p.add_argument("--boundary", choices=VARIABLES, help="also the exact stability boundary along this key per point")
    p.add_argument(
        "--jobs",
        type=_jobs,
        default=None,
        metavar="N",
        help="local worker processes (default: every core for eigen/simulate points; for lockstep, "
        "the cores divided by N peers)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="evaluate the points on this Dask cluster instead (pip install 'haptic-coop[cluster]')",
    )
    p.add_argument("--delays", default=None, help="the earlier form: delay_ms values, 'a:b' (1 ms steps) or a list")
    p.add_argument("--out", help="output folder for sweep.json, sweep.csv and sweep.png")
    p.set_defaults(module="sweep")


def _add_config(sub) -> None:
    p = sub.add_parser("config", help="print a resolved, validated config (or list the shipped ones)")
    p.add_argument("config", nargs="?", help="YAML config: a path, or a shipped one by name")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a config key (repeatable)",
    )
    p.add_argument("--json", action="store_true", help="JSON instead of YAML")
    p.add_argument("--list", action="store_true", help="list the shipped configs")
    p.set_defaults(module="config")


def _add_device(sub) -> None:
    p = sub.add_parser("device", help="a haptic device: check that it reads and takes a small force")
    what = p.add_subparsers(dest="action", required=True, parser_class=_Parser)
    c = what.add_parser("check", help="read a device for a few seconds, then a small force ramp within its limit")
    c.add_argument("target", help="a driver's name (fake, touch, forcedimension, …) or a config naming one")
    c.add_argument("--user", type=int, default=0, help="with a config: the user whose device to check (default 0)")
    c.add_argument(
        "--option",
        dest="options",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="with a driver's name: a users[i].device key (force_limit_n, axis, …) or a driver option",
    )
    c.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="with a config: override a key (repeatable)",
    )
    c.add_argument("--seconds", type=float, default=2.0, help="how long to read with force zero [s]")
    c.add_argument("--force-n", type=float, default=0.2, help="the ramp's top force [N], within the device's limit")
    c.add_argument("--rate-hz", type=float, default=1000.0, help="with a driver's name: the read rate [Hz]")
    c.add_argument("--json", action="store_true", help="print the result as JSON")
    c.add_argument("--quiet", action="store_true", help="print nothing but errors")
    c.set_defaults(module="device")
    f = what.add_parser("force", help="the human force a saved run's device motion implies, as a force profile CSV")
    f.add_argument("run", help="the run folder (summary.json, trace.npz)")
    f.add_argument("--user", type=int, default=0, help="whose device (default 0)")
    f.add_argument("--out", help="the CSV to write (default: RUN/force-<user>.csv)")
    f.add_argument("--mass-kg", type=float, help="the device's m_HD [kg] (default: the run's config)")
    f.add_argument("--damping", type=float, help="the device's b_HD [N·s/m] (default: the run's config)")
    f.add_argument("--json", action="store_true", help="print the written file as JSON")
    f.add_argument("--quiet", action="store_true", help="print nothing but errors")
    f.set_defaults(module="device")


def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="draw a saved run's figures again (a folder written by run or simulate)")
    p.add_argument("run", help="the run folder (summary.json, trace.npz)")
    p.add_argument("--out", help="where to write the figures (default: the run folder)")
    p.add_argument("--json", action="store_true", help="print the written files as JSON")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(module="plot")


def _add_compare(sub) -> None:
    p = sub.add_parser("compare", help="several saved runs side by side: a table, overlaid x(t) and Δ(t)")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders written by run or simulate")
    p.add_argument("--out", help="output folder for compare_positions.png and compare_delta.png")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(module="compare")


def keep_stdout_for_results() -> None:
    """Zenoh's own log (Rust) writes to file descriptor 1; the results (``--json``, tables) must
    be alone on stdout. So Python's sys.stdout moves to a duplicate of the original stdout and
    descriptor 1 becomes stderr's: Zenoh's lines land on stderr. Only for the process's real
    stdout (not when a test harness has replaced sys.stdout)."""
    if sys.stdout is not sys.__stdout__:
        return
    try:
        if sys.stdout.fileno() != 1:
            return
        sys.stdout.flush()
        fd = os.dup(1)
        os.dup2(2, 1)
        sys.stdout = os.fdopen(
            fd, "w", buffering=1 if os.isatty(fd) else -1, encoding=sys.stdout.encoding, errors=sys.stdout.errors
        )
    except (OSError, ValueError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    keep_stdout_for_results()
    try:
        module = importlib.import_module(f".{args.module}", __package__)
        return int(module.command(args) or 0)
    except ConfigError as exc:
        print(f"orchestrator {args.command}: error: {exc}", file=sys.stderr)
        return ExitStatus.USAGE
    except KeyboardInterrupt:  # (a command that had begun its work catches its own and writes what it has)
        print(f"orchestrator {args.command}: {NOTHING_DONE}", file=sys.stderr)
        return ExitStatus.INTERRUPTED
    except BrokenPipeError:  # `orchestrator … | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitStatus.OK
    finally:
        if argv is None:  # the process's own command line (not a caller's argv): the process ends next
            ignore_late_signals()


def ignore_late_signals() -> None:
    """The command's work is done and its status known: a Ctrl-C or SIGTERM from here to the
    interpreter's exit must not replace that status (the campaign's seed 149: a SIGINT as Python
    shut down ended the command by the signal, status −2, after a run that had ended 3)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, signal.SIG_IGN)
        except (ValueError, OSError):  # not the main thread (a caller's own)
            pass


if __name__ == "__main__":
    sys.exit(main())
