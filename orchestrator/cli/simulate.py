"""`orchestrator simulate CONFIG`: the in-process reference simulation alone."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from orchestrator.analysis import stability
from orchestrator.analysis.metrics import delta
from orchestrator.analysis.reference import simulate
from orchestrator.cli.common import ConfigError, load_config, print_json


def summarise(cfg: dict, trace, wall_s: float) -> dict:
    """The run's summary: final positions [m], Δ final [m], both stability verdicts, wall time [s]."""
    try:
        rho = stability.spectral_radius(cfg)
    except ConfigError:  # too long a delay line for a dense eigenvalue solve: no exact verdict
        rho = None
    with np.errstate(all="ignore"):
        final_delta = float(delta(trace.x_copy[-1]))
        return {
            "name": cfg["name"],
            "scheme": cfg["scheme"],
            "n_users": trace.n_users,
            "n_steps": trace.n_steps,
            "duration_s": float(trace.t_s[-1]),
            "delay_steps": int(stability.link_delay_steps(cfg).max()),
            "final_x_copy_m": trace.x_copy[-1].tolist(),
            "final_x_device_m": trace.x_device[-1].tolist(),
            "final_delta_m": final_delta if np.isfinite(final_delta) else None,
            "spectral_radius": rho,
            "stable_eigen": None if rho is None else rho < 1.0,
            "stable_simulated": not stability.diverges(trace),
            "wall_s": wall_s,
        }


def command(args) -> int:
    cfg = load_config(args)
    start = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore"):
        trace = simulate(cfg)
    wall = time.perf_counter() - start
    summary = summarise(cfg, trace, wall)
    if args.out:
        out = Path(args.out)
        from orchestrator.report.traces import write_traces

        files = write_traces(out, trace)
        if not args.no_plots:
            from orchestrator.report.plots import plot_delta, plot_positions

            label = (
                f"{cfg['name']}: {cfg['scheme']}, N={trace.n_users}, m_O={cfg['svo']['mass_kg']} kg, "
                f"K_T={cfg['coordination']['stiffness']:g} N/m"
            )
            files += [plot_positions(trace, out / "positions.png", label), plot_delta(trace, out / "delta.png", label)]
        summary["files"] = [str(p) for p in files] + [str(out / "summary.json")]
        (out / "summary.json").write_text(json.dumps({**summary, "config": cfg}, indent=2) + "\n")
    if args.json:
        print_json(summary)
    else:
        _print(summary)
    return 0


def _print(s: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.print(
        f"[bold]{s['name']}[/]: reference simulation, {s['scheme']}, N={s['n_users']}, "
        f"{s['duration_s']:g} s, delay {s['delay_steps']} step(s)"
    )
    table = Table()
    table.add_column("user", justify="right")
    table.add_column("x_HD final [m]", justify="right")
    table.add_column("x_O final [m]", justify="right")
    for i, (xd, xo) in enumerate(zip(s["final_x_device_m"], s["final_x_copy_m"], strict=False)):
        table.add_row(str(i + 1), f"{xd:.6g}", f"{xo:.6g}")
    console.print(table)
    d = s["final_delta_m"]
    console.print(f"Δ final = {d:.4g} m" if d is not None else "Δ final = (diverged)")
    rho = "n/a" if s["spectral_radius"] is None else f"{s['spectral_radius']:.6f}"
    console.print(f"stable: eigen {s['stable_eigen']} (ρ = {rho}), divergence detector {s['stable_simulated']}")
    console.print(f"wall time {s['wall_s'] * 1000:.1f} ms")
    for f in s.get("files", []):
        console.print(f"wrote {f}")
