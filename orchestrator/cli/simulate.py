"""`orchestrator simulate CONFIG`: the in-process reference simulation alone."""

from __future__ import annotations

from pathlib import Path

from haptic_coop.orchestrator.api.simulate import simulate
from haptic_coop.orchestrator.cli.common import console, load_config, output_dir, print_json, print_table, quiet
from haptic_coop.orchestrator.cli.run import rounding_notes
from haptic_coop.orchestrator.engine.run import new_run_id


def command(args) -> int:
    cfg = load_config(args)
    out = output_dir(args.out, Path("runs") / new_run_id(cfg))
    assert out is not None
    summary = {k: v for k, v in simulate(cfg, out=out, plots=not args.no_plots).summary.items() if k != "config"}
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
