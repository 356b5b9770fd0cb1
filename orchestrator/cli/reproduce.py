"""`orchestrator reproduce`: the paper's Tables I-III beside this model's (orchestrator.analysis.paper)."""

from __future__ import annotations

from orchestrator.analysis.paper import LABEL, PAPER_CONFIGS, json_shape, reproduce, rows
from orchestrator.cli.common import print_json


def command(args) -> int:
    result = reproduce(args.overrides)
    if args.json:
        print_json(json_shape(result))
    else:
        _print(result)
    return 0


def _print(result: dict) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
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
            table.add_row(*(escape(cell) for cell in row))
        console.print(table)
    d = result["details"]["traditional"]
    console.print(
        "grid: 0.001 kg / 100 N/m steps as in the paper; exact: the eigenvalue boundary (bisection to 1e-6); "
        "fixed K_T: at the Table I mass, "
        "K_T = 2000 N/m; fixed m_O: m_O = 0.15 kg at the Table II K_T."
    )
    console.print(
        f"Note: the paper's Table III value 0.047e-3 m (S_13, fixed mass) follows from Table II's rounded "
        f"positions (-0.025, -0.0251, -0.025 give Δ = {d['delta_from_paper_table2_rounded_m']:.3g} m); the "
        f"unrounded steady state gives {result['table3']['traditional']['delta_fixed_mass_m']:.3g} m "
        f"(gap F_h1/K_T, Δ = gap·√2/3)."
    )
    for s in PAPER_CONFIGS:
        dd = result["details"][s]
        console.print(
            f"{LABEL[s]}: steady state after {dd['duration_s'][0]:g} s / {dd['duration_s'][1]:g} s "
            f"(ρ = {dd['spectral_radius'][0]:.6f} / {dd['spectral_radius'][1]:.6f}; last step change "
            f"{dd['last_change_m'][0]:.1e} / {dd['last_change_m'][1]:.1e} m)"
        )
