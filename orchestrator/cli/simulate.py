"""`orchestrator simulate CONFIG`: the in-process reference simulation alone."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.metrics import delta_live
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.cli.common import (
    ConfigError,
    console,
    load_config,
    output_dir,
    print_json,
    print_table,
    quiet,
)
from haptic_coop.orchestrator.cli.run import rounding_notes
from haptic_coop.orchestrator.engine.run import new_run_id
from haptic_coop.orchestrator.report.atomic import write_text_atomic
from haptic_coop.orchestrator.report.plots import plot_delta, plot_positions
from haptic_coop.orchestrator.report.summary import membership_summary
from haptic_coop.orchestrator.report.traces import write_traces


def summarise(cfg: dict, trace, wall_s: float) -> dict:
    """The run's summary: final positions [m] (None: a user not live at the end), Δ final over
    the live ones [m], both stability verdicts (the trace's with its basis), the membership
    phases and events, wall time [s]."""
    try:
        rho = stability.spectral_radius(cfg)
    except ConfigError:  # too long a delay line for a dense eigenvalue solve: no exact verdict
        rho = None
    members = membership_summary(cfg, {})
    live = trace.live[-1]
    with np.errstate(all="ignore"):
        final_delta = float(delta_live(trace.x_copy[-1], live))
        stable, basis = stability.trace_verdict(cfg, trace) if rho is not None else (not stability.diverges(trace), "")
        return {
            "name": cfg["name"],
            "scheme": cfg["scheme"],
            "n_users": trace.n_users,
            "steps": trace.n_steps,
            "duration_s": float(trace.t_s[-1]),
            "delay_steps": int(stability.link_delay_steps(cfg).max()),
            "positions_final_m": [float(x) if on else None for x, on in zip(trace.x_copy[-1], live, strict=True)],
            "device_positions_final_m": [
                float(x) if on else None for x, on in zip(trace.x_device[-1], live, strict=True)
            ],
            "delta_final_m": final_delta if np.isfinite(final_delta) else None,
            "spectral_radius": rho,
            "stable_eigen": None if rho is None else rho < 1.0,
            "stable": stable,
            "stable_basis": basis,
            "membership": members,
            "wall_s": wall_s,
        }


def command(args) -> int:
    cfg = load_config(args)
    out = output_dir(args.out, Path("runs") / new_run_id(cfg))
    assert out is not None
    start = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore"):
        trace = simulate(cfg)
    wall = time.perf_counter() - start
    summary = summarise(cfg, trace, wall)
    files = write_traces(out, trace)
    if not args.no_plots:
        label = (
            f"{cfg['name']}: {cfg['scheme']}, N={trace.n_users}, m_O={cfg['svo']['mass_kg']:g} kg, "
            f"K_T={cfg['coordination']['stiffness']:g} N/m"
        )
        events = summary["membership"]["events"]
        files += [
            plot_positions(trace, out / "positions.png", label, events),
            plot_delta(trace, out / "delta.png", label, events),
        ]
    summary["files"] = [str(p) for p in files] + [str(out / "summary.json")]
    write_text_atomic(out / "summary.json", json.dumps({**summary, "config": cfg}, indent=2) + "\n")
    if args.json:
        print_json(summary)
    elif not quiet(args):
        _print(summary, cfg, out)
    return 0


def _print(s: dict, cfg: dict, out: Path) -> None:
    from rich.table import Table

    con = console()
    table = Table(
        title=f"{s['name']}: reference simulation, {s['scheme']}, N = {s['n_users']}, {s['duration_s']:g} s, "
        f"delay {s['delay_steps']} step(s)"
    )
    for col in ("user", "device x_HD final [m]", "copy x_O final [m]"):
        table.add_column(col, justify="right")
    for i, (xd, xo) in enumerate(zip(s["device_positions_final_m"], s["positions_final_m"], strict=True)):
        table.add_row(str(i), "left" if xd is None else f"{xd:.5f}", "left" if xo is None else f"{xo:.5f}")
    print_table(table)
    for e in s["membership"]["events"]:
        con.print(f"user {e['user']} {e['what']}s at step {e['step']} ({e['t_s']:g} s)")
    for note in s["membership"]["notes"]:
        con.print(f"note: {note}")
    d = s["delta_final_m"]
    con.print(f"Δ final: {d:.4g} m" if d is not None else "Δ final: none (diverged)")
    rho = "n/a (too many states)" if s["spectral_radius"] is None else f"{s['spectral_radius']:.6f}"
    verdict = {True: "yes", False: "no", None: "n/a"}
    con.print(
        f"stable: eigenvalues {verdict[s['stable_eigen']]} (ρ = {rho}), divergence detector {verdict[s['stable']]}"
        + (f" ({s['stable_basis']})" if s["stable_basis"] not in ("", "trace") else "")
    )
    for note in rounding_notes(cfg):
        con.print(note)
    con.print(f"wall time {s['wall_s'] * 1000:.1f} ms; written to {out}/")
