"""`orchestrator sweep CONFIG [--delays 1:20] [--vary svo.mass_kg|coordination.stiffness]`: boundaries against delay.

The analysis is orchestrator.analysis.sweep; also here: ``orchestrator stability CONFIG
--vary network.delay_ms`` (:func:`max_delay_command`), the largest stable delay.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

from orchestrator.analysis import stability
from orchestrator.analysis.sweep import SweepRow, max_stable_delay_steps, parse_delays, sweep_rows
from orchestrator.cli.common import load_config, print_json
from orchestrator.config import ConfigError
from orchestrator.report.analysis_plots import plot_sweep


def _print(rows: Sequence[SweepRow], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    unit = "kg" if rows[0].vary == "svo.mass_kg" else "N/m"
    t = Table(title=title)
    for col in ("delay [ms]", "steps", f"traditional [{unit}]", f"averaged [{unit}]", "trad / avg"):
        t.add_column(col, justify="right")
    by = {(r.delay_ms, r.scheme): r for r in rows}
    for d in sorted({r.delay_ms for r in rows}):
        tr, av = by.get((d, "traditional")), by.get((d, "averaged"))
        cell = lambda r: "-" if r is None else (f"{r.boundary:.6g}" if r.boundary is not None else r.case)  # noqa: E731
        ratio = tr.boundary / av.boundary if tr and av and tr.boundary and av.boundary else None
        steps = (tr or av).delay_steps
        t.add_row(f"{d:g}", str(steps), cell(tr), cell(av), "-" if ratio is None else f"{ratio:.3f}")
    Console().print(t)


def command(args) -> int:
    cfg = load_config(args)
    delays = parse_delays(args.delays)
    start = time.perf_counter()
    rows = sweep_rows(cfg, delays, args.vary)
    wall = time.perf_counter() - start
    title = (
        f"{args.vary} boundary against delay — {len(cfg['users'])} users, "
        f"K_T {cfg['coordination']['stiffness']:g} N/m, m_O {cfg['svo']['mass_kg']:g} kg (eigenvalues)"
    )
    result = {
        "vary": args.vary,
        "n_users": len(cfg["users"]),
        "rate_hz": cfg["rate_hz"],
        "rows": [asdict(r) for r in rows],
        "wall_s": wall,
    }
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
        with open(out / "sweep.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(asdict(rows[0])))
            w.writeheader()
            w.writerows(asdict(r) for r in rows)
        result["figure"] = str(plot_sweep(rows, out / "sweep.png", title))
    if args.json:
        print_json(result)
    else:
        _print(rows, title)
        if args.out:
            print(f"written to {args.out}/")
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
    last, scanned = max_stable_delay_steps(cfg)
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
    else:
        from rich.console import Console

        c = Console()
        b = result["boundary"]
        c.print(
            f"largest stable delay ({cfg['scheme']}, {len(cfg['users'])} users): "
            + ("none" if b is None else f"{b:g} ms ({last} steps)")
            + "; see `orchestrator sweep` for the curve"
        )
        if result["note"]:
            c.print(result["note"])
    return 0
