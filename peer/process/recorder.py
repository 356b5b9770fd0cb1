"""What a peer records at every step, and the streaming of it to the orchestrator while it runs."""

from __future__ import annotations

from typing import Callable

import numpy as np

from network.wire.control import STREAM_COLUMNS, STREAM_FIELDS, rows_message

# Recorded rows are streamed every ROWS_EVERY steps, ROWS_CHUNK rows per message at most
# (~1 kB with 3 users). Small and often, because measured here a put of ~9 kB or more from
# the loop thread stalled every peer's loop for 5-12 ms (20-50 missed deadlines per
# peer per run at 100-step chunks), while 10-row chunks cost nothing measurable.
ROWS_EVERY = 10
ROWS_CHUNK = 64


class Recorder:
    """Preallocated per-step columns of one site (:data:`network.wire.control.STREAM_COLUMNS`).

    Rows 0 … n_steps; row 0 is the initial state (``init``; None for a user who joins later:
    its first row is set when it joins). The physical columns are NaN where the site has no
    state (before it joined, after it left). ``used_step`` has shape (rows, N): the step of
    each other site's state used in the update producing the row (-1: none yet, not taken,
    and the site's own column). ``others``: the senders of the current update, in the order
    the inbox returns them (peer.process.loops.Site sets it at every membership change).
    """

    def __init__(self, n_steps: int, n_users: int, index: int, init: tuple[float, float, float, float] | None):
        rows = n_steps + 1
        self.index = index
        self.n_steps = n_steps
        self.columns: dict[str, np.ndarray] = {
            name: np.full(rows, np.nan) if dtype == "f8" else np.zeros(rows, dtype=dtype)
            for name, dtype, _ in STREAM_COLUMNS
            if name != "used_step"
        }
        self.columns["used_step"] = np.full((rows, n_users), -1, dtype=np.int64)
        c = self.columns
        self.x_device, self.v_device, self.x_copy, self.v_copy = c["x_device"], c["v_device"], c["x_copy"], c["v_copy"]
        self.f_coupling, self.f_coordination, self.f_human = c["f_coupling"], c["f_coordination"], c["f_human"]
        self.used_step, self.t_ns, self.work_ns = c["used_step"], c["t_ns"], c["work_ns"]
        self.others = [j for j in range(n_users) if j != index]
        if init is not None:
            self.first_row(0, init)
        self.steps_done = 0

    def first_row(self, k: int, state) -> None:
        """Row k is the site's initial state (step 0, or its join): the state, no forces."""
        self.x_device[k], self.v_device[k], self.x_copy[k], self.v_copy[k] = state
        self.f_coupling[k] = self.f_coordination[k] = self.f_human[k] = 0.0

    def rows(self, start: int, stop: int) -> dict[str, np.ndarray]:
        """Rows start … stop-1 of every column, in :data:`STREAM_FIELDS` order (views)."""
        return {name: self.columns[name][start:stop] for name in STREAM_FIELDS}

    def arrays(self) -> dict[str, np.ndarray]:
        """Rows 0 … steps_done of every column."""
        return self.rows(0, self.steps_done + 1)


class RowStreamer:
    """Publishes the rows recorded since the last call, so the orchestrator keeps a dead peer's
    trace up to its last chunk. Called from the loop thread (no extra thread competing for
    the GIL); ``put(payload)`` is the rows publisher's put."""

    def __init__(self, recorder: Recorder, put: Callable[[bytes], object]):
        self.recorder = recorder
        self.put = put
        self.sent_rows = 0  # rows 0 … sent_rows-1 are out

    def stream(self) -> None:
        """Send rows sent_rows … steps_done in chunks of at most ROWS_CHUNK; never raises."""
        rec = self.recorder
        end = rec.steps_done + 1
        start = self.sent_rows
        try:
            while start < end:
                stop = min(end, start + ROWS_CHUNK)
                self.put(rows_message(rec.index, start, rec.rows(start, stop)))
                start = stop
        except Exception:  # noqa: BLE001 — streaming must never cost the run (a closing session)
            return
        self.sent_rows = end
