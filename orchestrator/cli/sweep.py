"""`orchestrator sweep CONFIG --vary KEY=SPEC [--vary KEY=SPEC ...] [--method eigen|simulate|lockstep]`.

A sweep over any config keys (several --vary make a grid, the first key outermost), each
point validated like ``--set``; per point the exact verdict (eigen), the reference
simulation (simulate) or a lockstep run of real peers (lockstep), and with ``--boundary
KEY`` the exact stability boundary along KEY. Writes sweep.json, sweep.csv and sweep.png.

The earlier form stays: ``sweep CONFIG [--delays 1:20] [--vary svo.mass_kg|coordination.stiffness]``
(a --vary without ``=``) gives the boundary against network.delay_ms for both schemes.
Also here: ``orchestrator stability CONFIG --vary network.delay_ms`` (:func:`max_delay_command`).
"""

from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import asdict
from typing import Sequence

from haptic_coop.orchestrator.analysis import stability as exact
from haptic_coop.orchestrator.analysis import sweep as grid_sweep
from haptic_coop.orchestrator.analysis.scaling import RATIO_SCHEMES
from haptic_coop.orchestrator.analysis.sweep import SweepRow, parse_delays, sweep_rows
from haptic_coop.orchestrator.api.errors import Interrupted
from haptic_coop.orchestrator.api.stability import max_delay_summary
from haptic_coop.orchestrator.api.sweep import failed_line, sweep, sweep_title
from haptic_coop.orchestrator.cli.common import (
    console,
    load_config,
    output_dir,
    print_json,
    print_table,
    progress,
    quiet,
)
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.engine.launch import install_signal_handlers
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.orchestrator.report.analysis_plots import plot_sweep
from haptic_coop.peer.model.params import human_indices


def _print(rows: Sequence[SweepRow], title: str) -> None:
    """The earlier form's table: a column per scheme (in the given order), and the paper's ratio of
    its two schemes where both were swept."""
    from rich.table import Table

    unit = exact.UNITS.get(rows[0].vary, "N/m")
    swept = list(dict.fromkeys(r.scheme for r in rows))
    pair = RATIO_SCHEMES if all(s in swept for s in RATIO_SCHEMES) else None
    t = Table(title=title)
    columns = ["delay [ms]", "steps", *(f"{s} [{unit}]" for s in swept)] + ([" / ".join(pair)] if pair else [])
    for col in columns:
        t.add_column(col, justify="right")
    by = {(r.delay_ms, r.scheme): r for r in rows}
    cell = lambda r: "-" if r is None else (f"{r.boundary:.6g}" if r.boundary is not None else r.boundary_case)  # noqa: E731
    for d in sorted({r.delay_ms for r in rows}):
        here = [by.get((d, s)) for s in swept]
        cells = [f"{d:g}", str(next(r for r in here if r).delay_steps), *(cell(r) for r in here)]
        if pair:
            a, b = by.get((d, pair[0])), by.get((d, pair[1]))
            ratio = a.boundary / b.boundary if a and b and a.boundary and b.boundary else None
            cells.append("-" if ratio is None else f"{ratio:.3f}")
        t.add_row(*cells)
    print_table(t)


def command(args) -> int:
    varies = [v for v in args.vary if "=" in v]
    legacy = [v for v in args.vary if "=" not in v]
    if varies and (legacy or args.delays is not None):
        raise ConfigError("--vary: use KEY=SPEC grids, or the earlier --delays with --vary svo.mass_kg, not both")
    if varies:
        return grid_command(args, varies)
    if args.jobs is not None or args.scheduler is not None:
        raise ConfigError("--jobs/--scheduler: for --vary KEY=SPEC grids (the earlier --delays form runs here)")
    return delay_command(args, legacy[-1] if legacy else "svo.mass_kg")


def grid_command(args, texts: list[str]) -> int:
    """The general sweep (module docstring)."""
    out = output_dir(args.out)
    cfg = load_config(args)
    varies = dict(grid_sweep.parse_varies(texts))
    install_signal_handlers()  # SIGTERM and SIGHUP end the sweep as Ctrl-C does: the points done are written
    status = ExitStatus.OK
    total = grid_sweep.grid_size(varies)
    with progress(total, f"sweep ({args.method})", enabled=not quiet(args), ticking=False) as advance:
        try:
            result = sweep(
                cfg,
                varies,
                method=args.method,
                boundary=args.boundary,
                jobs=args.jobs,
                scheduler=args.scheduler,
                out=out,
                on_point=lambda done, total, row: advance(", ".join(f"{k}={row[k]}" for k in varies)),
            )
        except Interrupted as exc:
            result, status = exc.result, ExitStatus.INTERRUPTED
    s = result.summary
    if args.json:
        print_json(s)
    elif not quiet(args):
        _print_grid(s, sweep_title(cfg, s))
    if status == ExitStatus.INTERRUPTED:
        where = f"; written to {out}/" if out is not None else ""
        done = f"{len(s['rows'])} of {s['n_points']} points"
        print(f"orchestrator sweep: interrupted after {done}{where}", file=sys.stderr)
        return status
    line = failed_line(result)
    if line:
        print(f"orchestrator sweep: error: {line}", file=sys.stderr)
        return ExitStatus.RUN_FAILED
    return status


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return ", ".join(_cell(v) for v in value)
    return str(value)


def _print_grid(result: dict, title: str) -> None:
    from rich.table import Table

    units = {
        "spectral_radius": "",
        "delta_final_m": " [m]",
        "positions_final_m": " [m]",
        "reference_max_error_m": " [m]",
        "wall_s": " [s]",
        "delay_steps": " [steps]",
        "boundary": " [kg]" if result["boundary_along"] == "svo.mass_kg" else " [N/m]",
    }
    columns = list(dict.fromkeys(k for r in result["rows"] for k in r))
    t = Table(title=title)
    for c in columns:
        t.add_column(c + units.get(c, ""), justify="left" if c in result["keys"] else "right")
    for r in result["rows"]:
        t.add_row(*(_cell(r.get(c)) for c in columns))
    print_table(t)


def delay_command(args, vary: str) -> int:
    """The earlier form: boundaries along ``vary`` against network.delay_ms, both schemes."""
    out = output_dir(args.out)
    cfg = load_config(args)
    delays = parse_delays(args.delays or "1:20")
    start = time.perf_counter()
    with progress(len(delays) * 2, "sweep", enabled=not quiet(args)) as advance:
        rows = sweep_rows(cfg, delays, vary, on_row=lambda r: advance(f"{r.delay_ms:g} ms {r.scheme}"))
    wall = time.perf_counter() - start
    title = (
        f"{vary} boundary against delay — {len(human_indices(cfg))} users, "
        f"K_T {cfg['coordination']['stiffness']:g} N/m, m_O {cfg['svo']['mass_kg']:g} kg (eigenvalues)"
    )
    result = {
        "vary": vary,
        "n_users": len(human_indices(cfg)),
        "rate_hz": cfg["rate_hz"],
        "rows": [asdict(r) for r in rows],
        "wall_s": wall,
    }
    if out is not None:
        (out / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
        with open(out / "sweep.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(asdict(rows[0])))
            w.writeheader()
            w.writerows(asdict(r) for r in rows)
        result["files"] = [
            str(out / "sweep.json"),
            str(out / "sweep.csv"),
            str(plot_sweep(rows, out / "sweep.png", title)),
        ]
    if args.json:
        print_json(result)
    elif not quiet(args):
        _print(rows, title)
        if out is not None:
            console().print(f"written to {out}/")
    return 0


def max_delay_command(args) -> int:
    """``orchestrator stability CONFIG --vary network.delay_ms``: the largest stable delay, whole steps."""
    if args.method != "eigen":
        raise ConfigError(
            f"--vary network.delay_ms: only --method eigen is supported, got {args.method!r} "
            f"(for the curve against delay see `orchestrator sweep`)"
        )
    cfg = load_config(args)
    with progress(None, "scanning delay steps", enabled=not quiet(args)) as advance:
        result = max_delay_summary(cfg, on_step=lambda d: advance(f"{d} steps"))
    last = result["boundary_steps"]
    if args.json:
        print_json(result)
    elif not quiet(args):
        c = console()
        b = result["boundary"]
        c.print(
            f"largest stable delay ({cfg['scheme']}, {len(cfg['users'])} users): "
            + ("none" if b is None else f"{b:g} ms ({last} steps)")
            + "; see `orchestrator sweep` for the curve"
        )
        if result["note"]:
            c.print(result["note"])
    return 0
