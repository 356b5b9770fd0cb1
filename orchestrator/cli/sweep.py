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
import time
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis import sweep as grid_sweep
from haptic_coop.orchestrator.analysis.sweep import SweepRow, max_stable_delay_steps, parse_delays, sweep_rows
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
from haptic_coop.orchestrator.report.analysis_plots import plot_grid, plot_sweep


def _print(rows: Sequence[SweepRow], title: str) -> None:
    from rich.table import Table

    unit = "kg" if rows[0].vary == "svo.mass_kg" else "N/m"
    t = Table(title=title)
    for col in ("delay [ms]", "steps", f"traditional [{unit}]", f"averaged [{unit}]", "trad / avg"):
        t.add_column(col, justify="right")
    by = {(r.delay_ms, r.scheme): r for r in rows}
    for d in sorted({r.delay_ms for r in rows}):
        tr, av = by.get((d, "traditional")), by.get((d, "averaged"))
        cell = lambda r: "-" if r is None else (f"{r.boundary:.6g}" if r.boundary is not None else r.boundary_case)  # noqa: E731
        ratio = tr.boundary / av.boundary if tr and av and tr.boundary and av.boundary else None
        steps = (tr or av).delay_steps
        t.add_row(f"{d:g}", str(steps), cell(tr), cell(av), "-" if ratio is None else f"{ratio:.3f}")
    print_table(t)


def command(args) -> int:
    varies = [v for v in args.vary if "=" in v]
    legacy = [v for v in args.vary if "=" not in v]
    if varies and (legacy or args.delays is not None):
        raise ConfigError("--vary: use KEY=SPEC grids, or the earlier --delays with --vary svo.mass_kg, not both")
    if varies:
        return grid_command(args, varies)
    return delay_command(args, legacy[-1] if legacy else "svo.mass_kg")


def grid_command(args, texts: list[str]) -> int:
    """The general sweep (module docstring)."""
    out = output_dir(args.out)
    cfg = load_config(args)
    varies = grid_sweep.parse_varies(texts)
    points = grid_sweep.grid(cfg, varies)
    if args.method == "lockstep":
        from haptic_coop.orchestrator.engine.launch import install_signal_handlers
        from haptic_coop.orchestrator.engine.sweep import evaluate_lockstep as evaluate

        install_signal_handlers()
    else:
        evaluate = grid_sweep.evaluate_simulate if args.method == "simulate" else grid_sweep.evaluate_eigen
    keys = [k for k, _ in varies]
    rows = []
    start = time.perf_counter()
    with progress(len(points), f"sweep ({args.method})", enabled=not quiet(args)) as advance:
        for values, c in points:
            row = {**values, **evaluate(c)}
            if args.boundary:
                row.update(grid_sweep.evaluate_boundary(c, args.boundary))
            rows.append(row)
            advance(", ".join(f"{k}={v}" for k, v in values.items()))
    metric = "boundary" if args.boundary else "delta_final_m" if args.method != "eigen" else "spectral_radius"
    result = {
        "method": args.method,
        "keys": keys,
        "boundary_along": args.boundary,
        "metric": metric,
        "n_points": len(rows),
        "rows": rows,
        "wall_s": time.perf_counter() - start,
    }
    title = f"{cfg['name']}: {metric} over {' × '.join(keys)} ({args.method}, N = {len(cfg['users'])})"
    if out is not None:
        result["files"] = [str(p) for p in _write_grid(out, result, title)]
    if args.json:
        print_json(result)
    elif not quiet(args):
        _print_grid(result, title)
    return 0


def _write_grid(out: Path, result: dict, title: str) -> list[Path]:
    paths = [out / "sweep.json", out / "sweep.csv"]
    paths[0].write_text(json.dumps(result, indent=2) + "\n")
    columns = list(dict.fromkeys(k for r in result["rows"] for k in r))
    with open(paths[1], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(result["rows"])
    along = result["boundary_along"]
    label = None if not along else "minimum stable m_O [kg]" if along == "svo.mass_kg" else "maximum stable K_T [N/m]"
    paths.append(plot_grid(result["rows"], result["keys"], result["metric"], out / "sweep.png", title, label))
    return paths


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
        f"{vary} boundary against delay — {len(cfg['users'])} users, "
        f"K_T {cfg['coordination']['stiffness']:g} N/m, m_O {cfg['svo']['mass_kg']:g} kg (eigenvalues)"
    )
    result = {
        "vary": vary,
        "n_users": len(cfg["users"]),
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
    start = time.perf_counter()
    with progress(None, "scanning delay steps", enabled=not quiet(args)) as advance:
        last, scanned = max_stable_delay_steps(cfg, on_step=lambda d: advance(f"{d} steps"))
    rate = float(cfg["rate_hz"])
    result = {
        "vary": "network.delay_ms",
        "method": "eigen",
        "boundary": None if last is None else last * 1000.0 / rate,
        "boundary_steps": last,
        "first_unstable_steps": scanned if last is None or last < scanned else None,
        "stable_side": "below",
        "config_value": float(cfg["network"]["delay_ms"]),
        "stable": stability.is_stable(cfg),
        "n_users": len(cfg["users"]),
        "scheme": cfg["scheme"],
        "wall_s": time.perf_counter() - start,
        "note": (
            "unstable already at 1 step"
            if last is None
            else f"stable at every delay up to the scan's end ({scanned} steps)"
            if last == scanned
            else ""
        ),
    }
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
