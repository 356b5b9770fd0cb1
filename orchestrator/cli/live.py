"""The live view of ``orchestrator run`` on a terminal: a progress line and, per user, the copy
position x_O, its velocity, the step, the deadline-miss rate (realtime), and Δ, redrawn ~10 Hz
from the peers' status messages (orchestrator.report.live.snapshot). Nothing when stderr is
not a terminal (piped output stays clean), with ``--quiet``/``--json``; ``--no-live`` keeps
the progress line alone. It is transient: the run's table replaces it when the run ends."""

from __future__ import annotations

import time
from typing import Any

from haptic_coop.orchestrator.report.live import Snapshot, snapshot

REFRESH_HZ = 10.0
TABLE_FRAME_LINES = 8  # the progress line, the table's borders and header, the Δ row: what a row count leaves
MISSES_COLUMN = "deadline misses [%]"  # the live and the final table's name for the share of late updates


def _num(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


class LiveView:
    """``update(statuses)`` from the orchestrator's supervision loop; rich redraws on its own thread."""

    def __init__(
        self,
        enabled: bool,
        n_users: int,
        n_steps: int,
        clock: str,
        table: bool = True,
        servers: tuple[int, ...] = (),
        schedule: tuple[tuple[int, int], ...] | None = None,
    ):
        self.n_users = n_users
        self.schedule = schedule  # per user: planned (first update, leave), for the words of its state
        self.servers = servers
        self.n_steps = n_steps
        self.realtime = clock == "realtime"
        self.clock = clock
        self.table = table
        self.statuses: dict[int, dict] = {}
        self.t0 = time.monotonic()
        self.live = None
        if enabled:
            from rich.console import Console
            from rich.live import Live

            self.live = Live(
                get_renderable=self.render,
                console=Console(stderr=True),
                refresh_per_second=REFRESH_HZ,
                transient=True,
                redirect_stdout=False,
                redirect_stderr=True,  # the run's announcements print above the view
            )
            self.live.start()

    def update(self, statuses: dict[int, dict]) -> None:
        self.statuses = statuses  # one assignment: the drawing thread sees the old dict or the new one

    def render(self):
        from rich.console import Group

        snap = snapshot(self.statuses, self.n_users, self.realtime, self.servers, self.schedule)
        head = self._header(snap)
        if not self.table:
            return head
        height = self.live.console.size.height if self.live is not None else 10**6
        return Group(head, self._table(snap, max_rows=max(1, height - TABLE_FRAME_LINES)))

    def _header(self, snap: Snapshot):
        from rich.progress_bar import ProgressBar
        from rich.table import Table

        total = snap.n_steps or self.n_steps
        grid = Table.grid(padding=(0, 1))
        grid.add_row(
            f"[bold]{self.clock} run",
            ProgressBar(total=total, completed=snap.step_min, width=40),
            f"{snap.step_min}/{total}",
            f"{time.monotonic() - self.t0:.1f} s",
            "" if self.table or snap.delta_m is None else f"Δ {snap.delta_m:.3e} m",
        )
        return grid

    def _table(self, snap: Snapshot, max_rows: int):
        """Per user a row, as many as the terminal holds (``max_rows``): the rest in one summary row,
        the Δ row always last."""
        from rich.table import Table
        from rich.text import Text

        t = Table()
        columns = ["user", "state", "step", "x_O [m]", "ẋ_O [m/s]"]
        if self.realtime:
            columns += [MISSES_COLUMN, "late max [µs]"]
        for col in columns:
            t.add_column(Text(col), justify="left" if col == "state" else "right")  # Text: "[m]" is no markup
        shown = snap.rows if len(snap.rows) <= max_rows else snap.rows[: max(0, max_rows - 1)]
        for r in shown:
            cells = [str(r.user), r.state, _num(r.step, "d"), _num(r.x_copy_m, ".5f"), _num(r.v_copy_m_s, ".3g")]
            if self.realtime:
                cells += [_num(None if r.miss_rate is None else 100 * r.miss_rate, ".2f"), _num(r.late_us_max, ".0f")]
            t.add_row(*map(Text, cells))
        rest = snap.rows[len(shown) :]
        if rest:
            steps = [r.step for r in rest if r.step is not None]
            span = f"steps {min(steps)}–{max(steps)}" if steps else "no status yet"
            t.add_row(Text(f"+{len(rest)}"), Text(f"more users ({span})"), *[""] * (len(columns) - 2))
        t.add_section()
        t.add_row(
            Text("Δ [m]"), "", "", _num(snap.delta_m, ".3e"), f"over {snap.live} copies", *[""] * (len(columns) - 5)
        )
        return t

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None
