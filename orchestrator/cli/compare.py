"""`orchestrator compare RUN_DIR... [--out DIR] [--json]`: several saved runs side by side."""

from __future__ import annotations

from haptic_coop.orchestrator.cli.common import console, output_dir, print_json, print_table, quiet
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.report.compare import COMPARE_COLUMNS, compare_rows, plot_compare, read_run


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.5g}"
    if isinstance(value, list):  # per user: one line each (a list of numbers would wrap mid-number)
        return "\n".join(_cell(v) for v in value)
    return str(value)


def command(args) -> int:
    if len(args.runs) < 2:
        raise ConfigError("compare: give at least two run folders")
    out = output_dir(args.out)
    runs = [read_run(p) for p in args.runs]
    rows = compare_rows(runs)
    files = [str(p) for p in plot_compare(runs, out)] if out is not None else []
    if args.json:
        print_json({"runs": rows, "files": files})
        return 0
    if quiet(args):
        return 0
    print_table(compare_table(rows))
    if files:
        console().print("figures: " + ", ".join(files))
    return 0


def compare_table(rows: list[dict]):
    """A quantity per row, a run per column (runs are few and quantities many: this keeps every
    number whole at 80 columns for four runs); a position per user on a row of its own."""
    from rich.table import Table
    from rich.text import Text  # "[m]" is rich markup in a plain string

    t = Table(title=f"{len(rows)} runs compared")
    t.add_column("quantity", justify="left", overflow="fold")
    for k in range(len(rows)):
        t.add_column(f"#{k + 1}", justify="right", overflow="fold")
    quantities = [("run", "run"), ("scheme", "scheme"), ("n_users", "N"), ("clock", "clock"), ("steps", "steps")]
    users = max((len(r.get("positions_final_m") or []) for r in rows), default=0)
    for key, header in quantities:
        t.add_row(Text(header), *(_cell(r.get(key)) for r in rows))
    for key, header in COMPARE_COLUMNS:
        if key == "positions_final_m":
            for i in range(users):
                t.add_row(Text(f"x_O final, user {i} [m]"), *(_cell(_user(r.get(key), i)) for r in rows))
            continue
        t.add_row(Text(header), *(_cell(r.get(key)) for r in rows))
    if any("health_verdict" in r for r in rows):
        t.add_row("health", *(_cell(r.get("health_verdict")) for r in rows))
    return t


def _user(values: list | None, i: int):
    return values[i] if values is not None and i < len(values) else None
