"""A run while it runs: the peers' newest status messages as one row per user, and Δ.

The orchestrator's supervision loop hands over every peer's newest parsed status
(network.wire.control.parse_status) about every 50 ms; :func:`snapshot` turns them into what
the live view of ``orchestrator run`` shows. Δ is eq. (16) (orchestrator.analysis.metrics)
over the newest copy positions x_O of the users that hold a state: the peers send their
status at their own steps (realtime: every 100th; lockstep: ~10 times a second), so the
positions may be a few steps apart — close enough to watch, not the Δ of the summary, which
comes from the traces row by row.
"""

from __future__ import annotations

from typing import Collection, Mapping, NamedTuple, Sequence

import numpy as np

from haptic_coop.orchestrator.analysis.metrics import delta
from haptic_coop.orchestrator.report.outcome import live_state
from haptic_coop.peer.model.membership import NEVER


class LiveRow(NamedTuple):
    user: int  # numbered from 0
    phase: str | None  # network.wire.control.PHASES; None: no status yet
    step: int | None  # updates done
    n_steps: int | None  # updates planned
    x_copy_m: float | None  # x_O after ``step`` [m]; None: no state (not joined yet, left)
    v_copy_m_s: float | None  # ẋ_O [m/s]
    miss_rate: float | None  # deadline misses / updates done (realtime); None in lockstep or before step 1
    late_us_max: float | None  # worst lateness of the last 100 updates [µs] (realtime)
    state: str  # what is happening to it, in words (orchestrator.report.outcome.live_state)


class Snapshot(NamedTuple):
    rows: list[LiveRow]
    delta_m: float | None  # Δ of the newest copy positions [m]; None while fewer than two copies have a state
    live: int  # how many copies went into delta_m
    step_min: int  # the slowest user's step (0 before any status)
    n_steps: int | None  # the planned updates (None before any status)


def snapshot(
    statuses: Mapping[int, Mapping],
    n_users: int,
    realtime: bool,
    servers: Collection[int] = (),
    schedule: Sequence[tuple[int, int]] | None = None,
) -> Snapshot:
    """The live view of ``statuses`` ({user: newest status body}) of a run of ``n_users`` nodes;
    ``schedule``: each user's planned (first update, leave) (peer.model.membership; default: all along).

    Δ leaves out a user without a state, one whose loop failed, one a survivor reported gone
    (its last status is stale), and the ``servers`` (a scheme's server nodes: not users)."""
    gone = {j for s in statuses.values() for j in s.get("gone") or []}
    rows, xs = [], []
    for i in range(n_users):
        s = statuses.get(i) or {}
        step = s.get("step")
        x = s.get("x_copy")
        miss = s["misses"] / step if realtime and step else None
        join, leave = schedule[i] if schedule else (0, NEVER)
        state = live_state(s or None, join=join, leave=leave)
        rows.append(
            LiveRow(i, s.get("phase"), step, s.get("n_steps"), x, s.get("v_copy"), miss, s.get("late_us_max"), state)
        )
        if x is not None and s.get("phase") != "failed" and i not in gone and i not in servers:
            xs.append(x)
    delta_m = float(delta(np.array(xs))) if len(xs) >= 2 else None
    steps = [r.step for r in rows if r.step is not None]
    planned = [r.n_steps for r in rows if r.n_steps is not None]
    return Snapshot(rows, delta_m, len(xs), min(steps) if len(steps) == n_users else 0, max(planned, default=None))
