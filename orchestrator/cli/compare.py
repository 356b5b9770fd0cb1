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
    if isinstance(value, list):
        return ", ".join(_cell(v) for v in value)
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
    from rich.table import Table

    t = Table(title=f"{len(rows)} runs compared")
    columns = [
        ("run", "run"),
        ("scheme", "scheme"),
        ("n_users", "N"),
        ("clock", "clock"),
        ("steps", "steps"),
        *COMPARE_COLUMNS,
    ] + ([("health_verdict", "health")] if any("health_verdict" in r for r in rows) else [])
    for key, header in columns:
        t.add_column(header, justify="left" if key in ("run", "scheme", "clock") else "right")
    for r in rows:
        t.add_row(*(_cell(r.get(key)) for key, _ in columns))
    print_table(t)
    if files:
        console().print("figures: " + ", ".join(files))
    return 0
