"""What every subcommand shares: the config with overrides, output folders checked before any work,
tables that stay whole when piped, progress on stderr, JSON output."""

from __future__ import annotations

import contextlib
import json
import sys
from typing import Any, Iterator

from haptic_coop.orchestrator.config import ConfigError, load, resolved
from haptic_coop.orchestrator.report.folders import output_dir
from haptic_coop.orchestrator.report.jsonable import jsonable


def load_config(args, **extra_overrides: Any) -> dict:
    """The resolved config dict of ``args.config`` with ``--set`` overrides (and extra key=value pairs)."""
    overrides = list(args.overrides) + [f"{k}={json.dumps(v)}" for k, v in extra_overrides.items() if v is not None]
    return resolved(load(args.config, overrides))


def console(stderr: bool = False):
    """A rich Console: colours and the terminal's width on a terminal; plain and unbounded when piped
    (so a table is never cut to 80 columns)."""
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    if stream.isatty():
        return Console(file=stream)
    return Console(file=stream, width=100_000, no_color=True, highlight=False, soft_wrap=True)


def print_table(table) -> None:
    """A rich Table on stdout; a Markdown table (whole, unwrapped, no colour) when stdout is not a terminal."""
    if sys.stdout.isatty():
        console().print(literal(table))
        return
    sys.stdout.write(markdown_table(table) + "\n")


def literal(table):
    """``table`` with its plain-string headers as literal text: a unit such as ``[m]`` or ``[kg]`` is
    rich markup syntax and would otherwise vanish from a terminal's table (cells hold numbers)."""
    from rich.text import Text

    for col in table.columns:
        if isinstance(col.header, str):
            col.header = Text(col.header)
    return table


def markdown_table(table) -> str:
    """The title (if any), then the header and rows of a rich Table as GitHub Markdown."""
    columns = list(table.columns)

    def text(value) -> str:
        # a pipe would end the Markdown cell, a line break the row (a header may wrap on a terminal)
        return str(getattr(value, "plain", value)).replace("|", "\\|").replace("\n", " ")

    cells = [[text(c.header)] + [text(x) for x in c.cells] for c in columns]
    widths = [max(3, *(len(v) for v in col)) for col in cells]

    def line(i: int) -> str:
        parts = []
        for col, c, w in zip(columns, cells, widths, strict=True):
            parts.append(c[i].rjust(w) if col.justify == "right" else c[i].ljust(w))
        return "| " + " | ".join(parts) + " |"

    rule = (
        "|"
        + "|".join(
            ("-" * (w + 1) + ":") if col.justify == "right" else "-" * (w + 2)
            for col, w in zip(columns, widths, strict=True)
        )
        + "|"
    )
    rows = [line(0), rule] + [line(i) for i in range(1, len(cells[0]) if cells else 1)]
    title = f"{table.title}\n\n" if table.title else ""
    return title + "\n".join(rows)


@contextlib.contextmanager
def progress(total: int | None, description: str, enabled: bool = True, ticking: bool = True) -> Iterator:
    """A rich progress bar on stderr while the block runs, when stderr is a terminal and ``enabled``.

    Yields ``advance(text="")``: one unit done (``text``: what is being done now). ``ticking=False``:
    the bar is redrawn at each unit only, by the caller's thread, so no thread of rich's runs (a
    sweep forks its workers inside the block: orchestrator.engine.executors).
    """
    if not (enabled and sys.stderr.isatty()):
        yield lambda text="": None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[now]}"),
        console=console(stderr=True),
        transient=True,
        auto_refresh=ticking,
    )
    task = bar.add_task(description, total=total, now="")
    with bar:
        yield lambda text="": bar.update(task, advance=1, now=text, refresh=not ticking)


def print_json(data: Any) -> None:
    json.dump(data, sys.stdout, indent=2, default=jsonable)
    sys.stdout.write("\n")


def quiet(args) -> bool:
    """No progress and no tables: ``--quiet``, or ``--json`` (stdout is the JSON)."""
    return bool(getattr(args, "quiet", False) or getattr(args, "json", False))


def say(args, text: str) -> None:
    """A line on stderr unless quiet."""
    if not quiet(args):
        print(text, file=sys.stderr, flush=True)


__all__ = [
    "ConfigError",
    "console",
    "load_config",
    "output_dir",
    "print_json",
    "print_table",
    "progress",
    "quiet",
    "say",
]
