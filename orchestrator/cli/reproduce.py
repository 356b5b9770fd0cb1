"""`orchestrator reproduce`: the paper's Tables I-III beside this model's (orchestrator.analysis.paper)."""

from __future__ import annotations

from pathlib import Path

from haptic_coop.orchestrator.analysis.metrics import delta
from haptic_coop.orchestrator.analysis.paper import (
    LABEL,
    PAPER_CONFIGS,
    STEPS_PER_SCHEME,
    figure_configs,
    json_shape,
    reproduce,
    rows,
    settled_positions,
)
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.cli.common import console, output_dir, print_json, print_table, progress, quiet
from haptic_coop.orchestrator.report.plots import plot_delta, plot_positions


def command(args) -> int:
    figures = output_dir(args.figures, option="--figures")
    with progress(
        STEPS_PER_SCHEME * len(PAPER_CONFIGS), "reproducing Tables I-III", enabled=not quiet(args)
    ) as advance:
        result = reproduce(on_step=advance)
    files = write_figures(figures, result) if figures is not None else []
    if args.json:
        print_json({**json_shape(result), **({"figures": [str(p) for p in files]} if files else {})})
    elif not quiet(args):
        _print(result)
        if files:
            console().print(f"figures written to {figures}/: " + ", ".join(p.name for p in files))
    return 0


def write_figures(out: Path, result: dict) -> list[Path]:
    """The paper's Figs 4-7 (positions and Δ over time) at the paper's values and this model's."""
    files = []
    for stem, title, cfg in figure_configs(result):
        trace = simulate(cfg)
        # the final Δ as Table III takes it: of the steady state, not of the figure's last (still moving) step
        x, settled_s, _ = settled_positions(cfg)
        final = (float(delta(x)), f"steady-state Δ (after {settled_s:g} s, as Table III)")
        files += [
            plot_positions(trace, out / f"{stem}_positions.png", title),
            plot_delta(trace, out / f"{stem}_delta.png", title, final=final),
        ]
    return files


def _print(result: dict) -> None:
    from rich.table import Table

    con = console()
    for title, table_rows in rows(result).items():
        table = Table(title=title, title_justify="left")
        for name, justify in (
            ("quantity", "left"),
            ("paper", "right"),
            ("this model", "right"),
            ("difference", "right"),
            ("relative", "right"),
        ):
            table.add_column(name, justify=justify)
        for row in table_rows:
            table.add_row(*row)
        print_table(table)
    d = result["details"]["traditional"]
    con.print(
        "grid: 0.001 kg / 100 N/m steps as in the paper; exact: the eigenvalue boundary (bisection to 1e-6); "
        "fixed K_T: at the Table I mass, "
        "K_T = 2000 N/m; fixed m_O: m_O = 0.15 kg at the Table II K_T."
    )
    con.print(
        f"Note: the paper's Table III value 0.047e-3 m (S_13, fixed mass) follows from Table II's rounded "
        f"positions (-0.025, -0.0251, -0.025 give Δ = {d['delta_from_paper_table2_rounded_m']:.3g} m); the "
        f"unrounded steady state gives {result['table3']['traditional']['delta_fixed_mass_m']:.3g} m "
        f"(gap F_h1/K_T, Δ = gap·√2/3)."
    )
    for s in PAPER_CONFIGS:
        dd = result["details"][s]
        con.print(
            f"{LABEL[s]}: steady state after {dd['duration_s'][0]:g} s / {dd['duration_s'][1]:g} s "
            f"(ρ = {dd['spectral_radius'][0]:.6f} / {dd['spectral_radius'][1]:.6f}; last step change "
            f"{dd['last_change_m'][0]:.1e} / {dd['last_change_m'][1]:.1e} m)"
        )
