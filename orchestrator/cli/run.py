"""`orchestrator run CONFIG`: N peer processes over Zenoh, traces collected, checked against the model.

The run itself is orchestrator.engine.run.execute; this module parses, shows progress,
writes the files (orchestrator.report.run_files) and prints the table.
"""

from __future__ import annotations

import sys
from pathlib import Path

from orchestrator.cli.common import load_config, print_json
from orchestrator.config import ConfigError
from orchestrator.engine.launch import ignore_interrupts, install_signal_handlers
from orchestrator.engine.run import execute, new_run_id
from orchestrator.report.run_files import write_outputs
from peer.model.params import n_steps as config_steps


class Progress:
    """A rich progress bar on stderr with live loop health (min step, misses, worst lateness)."""

    def __init__(self, enabled: bool, n_steps: int, clock: str):
        self.enabled = enabled
        self.bar = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total}"),
                TextColumn("{task.fields[health]}"),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=False,
            )
            self.task = self.bar.add_task(f"{clock} run", total=n_steps, health="")
            self.bar.start()

    def update(self, statuses: dict[int, dict], n: int) -> None:
        if not self.bar:
            return
        steps = [statuses.get(i, {}).get("step", 0) for i in range(n)]
        misses = sum(int(s.get("misses") or 0) for s in statuses.values())
        late = max((float(s.get("late_us_max") or 0.0) for s in statuses.values()), default=0.0)
        self.bar.update(
            self.task,
            completed=min(steps) if steps else 0,
            health=f"misses {misses}  late≤{late:.0f} µs  steps {steps}",
        )

    def close(self) -> None:
        if self.bar:
            self.bar.stop()


def print_table(s: dict, out: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    t = Table(
        title=f"{s['config'].get('name')} — {s['clock']}, {s['n_users']} peers, {s['steps']} steps "
        f"in {s['wall_s']:.2f} s"
    )
    for col in ("user", "copy x_O [m]", "reference [m]", "misses", "late p50 [µs]", "p99 [µs]", "max [µs]", "exit"):
        t.add_column(col, justify="right")
    ref = s.get("reference_positions_final_m") or [None] * s["n_users"]
    pos = s.get("positions_final_m") or [None] * s["n_users"]
    for p in s["peers"]:
        i = p["index"]
        f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
        t.add_row(
            str(i),
            f(pos[i], ".5f"),
            f(ref[i], ".5f"),
            f(p.get("deadline_misses"), "d"),
            f(p.get("lateness_us_p50"), ".0f"),
            f(p.get("lateness_us_p99"), ".0f"),
            f(p.get("lateness_us_max"), ".0f"),
            str(p.get("exit")),
        )
    console.print(t)
    d = s.get("delta_final_m")
    console.print(
        f"stable: {s.get('stable')}   Δ final: {d if d is None else format(d, '.4e')} m   "
        f"reference error: {s.get('reference_max_error_m')}   replay error: {s.get('replay_max_error_m')}"
    )
    if s.get("interrupted"):
        console.print("[yellow]interrupted: partial run[/yellow]")
    if s.get("error"):
        console.print(f"[red]error: {s['error']}[/red]")
    if out is not None:
        console.print(f"written to {out}/")


def command(args) -> int:
    cfg = load_config(args, clock=getattr(args, "clock", None))
    install_signal_handlers()
    run_id = new_run_id(cfg)
    out = Path(args.out) if args.out else Path("runs") / run_id
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    external = [int(x) for x in str(getattr(args, "remote", "") or "").split(",") if x.strip()]
    bar = Progress(not args.json and sys.stderr.isatty(), config_steps(cfg), cfg.get("clock", "realtime"))
    try:
        res = execute(
            cfg,
            run_id=run_id,
            log_dir=out / "logs",
            join_timeout_s=300.0 if external else 30.0,
            external=external,
            announce=lambda text: print(text, file=sys.stderr),
            on_progress=lambda statuses: bar.update(statuses, len(cfg["users"])),
        )
    finally:
        bar.close()
    with ignore_interrupts():
        write_outputs(out, res, plots=not getattr(args, "no_plots", False) and not res.summary.get("interrupted"))
    if args.json:
        print_json(res.summary)
    else:
        print_table(res.summary, out)
    return int(res.summary["exit_status"])
