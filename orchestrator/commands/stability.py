"""`orchestrator stability CONFIG --vary KEY [--method eigen|simulate]`: the stability boundary of any config."""
from __future__ import annotations

import sys
import time

from .common import load_config, print_json
from .. import stability


def command(args) -> int:
    if args.vary == "network.delay_ms":   # issue 5: the largest stable delay, by delay steps
        from .sweep import max_delay_command
        return max_delay_command(args)
    if args.method == "distributed":      # issue 5: bisection over lockstep runs of real peers
        from ..distributed_stability import command as distributed_command
        return distributed_command(args)
    cfg = load_config(args)
    start = time.perf_counter()
    b = stability.boundary(cfg, args.vary, method=args.method)
    wall = time.perf_counter() - start
    section, key = args.vary.split(".")
    result = {
        "vary": args.vary,
        "method": args.method,
        "boundary": b.value,
        "stable_side": b.stable_side,
        "bracket": list(b.bracket) if b.bracket else None,
        "resolution": b.resolution,
        "evaluations": b.evaluations,
        "note": b.note,
        "config_value": float(cfg[section][key]),
        "spectral_radius": stability.spectral_radius(cfg),
        "stable": stability.is_stable(cfg),
        "n_users": len(cfg["users"]),
        "scheme": cfg["scheme"],
        "integrator": cfg["integrator"],
        "delay_steps": int(stability.link_delay_steps(cfg).max()),
        "wall_s": wall,
    }
    if args.json:
        print_json(result)
    else:
        _print(result)
    return 0


def _print(r: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    unit = "kg" if r["vary"] == "svo.mass_kg" else "N/m"
    table = Table(title=f"stability along {r['vary']}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    bound = "none found" if r["boundary"] is None else f"{r['boundary']:.7g} {unit}"
    table.add_row(f"boundary ({r['method']})", bound)
    table.add_row("stable side", r["stable_side"])
    table.add_row("config value", f"{r['config_value']:g} {unit}")
    table.add_row("ρ at config (translation excl.)", f"{r['spectral_radius']:.6f}")
    table.add_row("stable at config", str(r["stable"]))
    table.add_row("N, scheme", f"{r['n_users']}, {r['scheme']}"); table.add_row("integrator, delay", f"{r['integrator']}, {r['delay_steps']} step(s)")
    table.add_row("verdicts, wall time", f"{r['evaluations']}, {r['wall_s'] * 1000:.0f} ms")
    console = Console()
    console.print(table)
    if r["note"]:
        console.print(r["note"])
