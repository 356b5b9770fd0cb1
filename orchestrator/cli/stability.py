"""`orchestrator stability CONFIG --vary KEY [--method eigen|simulate|distributed]`: a config's stability boundary."""

from __future__ import annotations

import sys

from haptic_coop.orchestrator.analysis import stability as exact
from haptic_coop.orchestrator.api.errors import RunNotMade
from haptic_coop.orchestrator.api.stability import DELAY, stability
from haptic_coop.orchestrator.cli.common import console, load_config, print_json, print_table, progress, quiet


def command(args) -> int:
    if args.vary == DELAY:  # the largest stable delay, by delay steps
        from haptic_coop.orchestrator.cli.sweep import max_delay_command

        return max_delay_command(args)
    if args.method == "distributed":  # bisection over lockstep runs of real peers
        return distributed_command(args)
    cfg = load_config(args)
    unit = exact.UNITS[args.vary]
    with progress(None, f"{args.vary} ({args.method})", enabled=not quiet(args) and args.method != "eigen") as advance:
        result = stability(
            cfg,
            args.vary,
            method=args.method,
            on_verdict=lambda v, ok: advance(f"{v:.6g} {unit}: {'stable' if ok else 'unstable'}"),
        ).summary
    if args.json:
        print_json(result)
    elif not quiet(args):
        _print(result)
    return 0


def _print(r: dict) -> None:
    from rich.table import Table

    unit = exact.UNITS[r["vary"]]
    table = Table(title=f"stability along {r['vary']}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    bound = "none found" if r["boundary"] is None else f"{r['boundary']:.7g} {unit}"
    table.add_row(f"boundary ({r['method']})", bound)
    table.add_row("stable side", r["stable_side"])
    table.add_row("config value", f"{r['config_value']:g} {unit}")
    rho = r["spectral_radius"]
    table.add_row("ρ at config (translation excl.)", "- (too many states)" if rho is None else f"{rho:.6f}")
    table.add_row("stable at config", "yes" if r["stable"] else "no")
    table.add_row("N, scheme", f"{r['n_users']}, {r['scheme']}")
    table.add_row("integrator, delay", f"{r['integrator']}, {r['delay_steps']} step(s)")
    table.add_row("verdicts, wall time", f"{r['evaluations']}, {r['wall_s'] * 1000:.0f} ms")
    if r["phases"]:
        table.add_row("eigenvalues", str(r["phases"][0]["method_detail"]))
    if r.get("critical_mode"):
        table.add_row("mode that crosses", f"{r['critical_mode']} (past the boundary)")
    print_table(table)
    if len(r["phases"]) > 1:
        print_table(_phase_table(r["phases"]))
    if r["note"]:
        console().print(r["note"])


def _phase_table(phases: list[dict]):
    """One row per membership phase: when, who, N_live, copy mass, ρ, verdict (the overall one is the worst)."""
    from rich.table import Table

    t = Table(title="membership phases (the config is stable iff every phase is)")
    for col in ("updates", "time [s]", "live users", "N_live", "m_O/N [kg]", "ρ", "stable"):
        t.add_column(col, justify="right")
    for p in phases:
        rho = "-" if p["spectral_radius"] is None else f"{p['spectral_radius']:.6f}"
        mass = "-" if p["copy_mass_kg"] is None else f"{p['copy_mass_kg']:.4g}"
        t.add_row(
            f"{p['start_step']}–{p['end_step']}",
            f"{p['start_s']:g}–{p['end_s']:g}",
            ", ".join(str(i) for i in p["live"]) or "none",
            str(p["n_live"]),
            mass,
            rho,
            ("yes" if p["stable"] else "no") + ("" if p["coordinated"] else " (not coordinated)"),
        )
    return t


def distributed_command(args) -> int:
    """The ``--method distributed`` branch of ``orchestrator stability``: prints a table or JSON; exit 0/1."""
    from haptic_coop.orchestrator.engine.distributed_stability import RunVerdict
    from haptic_coop.orchestrator.engine.launch import install_signal_handlers

    cfg = load_config(args)
    install_signal_handlers()
    unit = exact.UNITS[args.vary]
    try:
        with progress(None, f"{args.vary} (lockstep runs)", enabled=not quiet(args)) as advance:

            def show(r: RunVerdict) -> None:
                advance(
                    f"{r.value:.6g} {unit}: {'stable' if r.stable else 'unstable'} ({r.steps} steps, {r.wall_s:.1f} s)"
                )

            result = stability(cfg, args.vary, method="distributed", on_verdict=show).summary
    except RunNotMade as exc:
        print(f"orchestrator stability: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print_json(result)
    elif not quiet(args):
        _print_distributed(result)
    return 0 if result["boundary"] is not None else 1


def _print_distributed(r: dict) -> None:
    from rich.table import Table

    unit = exact.UNITS[r["vary"]]
    t = Table(title=f"stability along {r['vary']} — {r['n_users']} real peer processes, lockstep, {r['scheme']}")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("boundary (distributed)", "none found" if r["value"] is None else f"{r['value']:.6g} {unit}")
    t.add_row("boundary (eigen)", f"{r['eigen_value']:.6g} {unit}")
    if r["relative_difference"] is not None:
        t.add_row("difference", f"{100 * r['relative_difference']:+.3f} %")
        t.add_row("bracket (stable, unstable)", f"{r['bracket'][0]:.6g}, {r['bracket'][1]:.6g}")
    t.add_row("stable side", r["stable_side"])
    t.add_row("runs × duration", f"{len(r['runs'])} × {r['duration_s']:g} s")
    worst = max((x["reference_max_error_m"] or 0.0 for x in r["runs"]), default=0.0)
    t.add_row("max |x_O − reference|", f"{worst:.3g} m")
    t.add_row("wall time", f"{r['wall_s']:.1f} s")
    print_table(t)
    if r["note"]:
        console().print(r["note"])
