"""What a peer records at every step, in memory that does not grow with the run, and where the rows go.

The :class:`Recorder` holds only the rows not yet handed to its sink (at most
:data:`BUFFER_ROWS`); :meth:`Recorder.flush`, called from the loop once ``steps_done``
reaches ``next_flush`` (every SPOOL_EVERY or ROWS_EVERY steps), hands them over and
reuses the buffer. The :class:`RowSink` appends them to a local spool
file when the peer shares the orchestrator's file system (launched locally or in a
network namespace: cheap, and nothing to send), else publishes them on ``rows/<i>``
(a peer on another host); if the spool cannot be written (a full disk), it publishes
instead from then on. Either way the orchestrator has every row up to the last flush,
also of a peer that dies.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from haptic_coop.network.transport import LEASE_MS
from haptic_coop.network.wire.control import STREAM_COLUMNS, STREAM_FIELDS, rows_message

# Rows go to the sink every ROWS_EVERY steps, ROWS_CHUNK rows per message at most (~1 kB
# with 3 users). Small and often, because measured here a put of ~9 kB or more from the
# loop thread stalled every peer's loop for 5-12 ms, while 10-row chunks cost nothing
# measurable; a dead peer's trace lacks at most its last ROWS_EVERY rows.
ROWS_EVERY = 10
ROWS_CHUNK = 64
# A spool file costs one write per flush and nothing on the network: the loop flushes to it
# every SPOOL_EVERY steps (a killed peer's spool lacks at most its last SPOOL_EVERY rows).
SPOOL_EVERY = ROWS_CHUNK
BUFFER_ROWS = 256  # rows held before a flush is forced (the loop flushes every RowSink.every steps)
# Published rows held while the orchestrator is away (RowSink): a lockstep hour of 3 users is ~400 MB.
HOLD_BYTES = 256 * 2**20
# ... and those published this long before it went: the link lease (network.transport.LEASE_MS,
# how long a paused orchestrator's link lives on) and a margin; ~5 MB at 1 kHz, 3 users.
RECENT_S = LEASE_MS / 1000 + 10.0


def _empty(dtype: str, n_users: int | None = None):
    shape = (BUFFER_ROWS, n_users) if n_users else BUFFER_ROWS
    return np.full(shape, np.nan) if dtype == "f8" else np.full(shape, -1 if n_users else 0, dtype=dtype)


class RowSink:
    """Where flushed rows go: ``spool`` (a path on this machine, appended frame by frame) and/or
    ``put`` (the rows publisher's put). ``spool_error``: why the spool was given up, if it was.

    ``away()`` says whether the orchestrator is away now (its liveliness token gone: paused past
    the link lease, cut off). A row published then would reach nobody (Zenoh keeps nothing for
    a subscriber that is not there), and the rows queued for it when its link was closed are
    gone with the link. So published rows are held while it is away, in order, up to
    :data:`HOLD_BYTES`, and the frames published in the :data:`RECENT_S` before it went are
    kept too; when it is back they are all published again (by the next write, or by
    :meth:`release`: the peer's linger loop, once its own loop has ended). The orchestrator
    keeps one copy of each chunk (by its first row), so what it had already costs nothing.
    Rows beyond the bound are not held: the trace lacks them and the verdict says so
    (``steps_missing``)."""

    def __init__(
        self, spool: str | None, put: Callable[[bytes], object] | None, away: Callable[[], bool] = lambda: False
    ):
        self.put = put
        self.away = away
        self.spool_error: str | None = None
        self._fd: int | None = None
        self._held: deque[bytes] = deque()
        self._held_bytes = 0
        self._recent: deque[tuple[float, bytes]] = deque()  # (monotonic time, frame) of the last RECENT_S
        self._lock = threading.Lock()  # write() on the loop thread, release() on the linger loop
        if spool:
            try:
                self._fd = os.open(spool, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
            except OSError as exc:
                self.spool_error = f"{spool}: {exc.strerror}"

    @property
    def every(self) -> int:
        """Steps between flushes: SPOOL_EVERY to a spool file, ROWS_EVERY when the rows are published."""
        return SPOOL_EVERY if self._fd is not None else ROWS_EVERY

    def write(self, frame: bytes) -> None:
        """One rows message: to the spool (unbuffered: a killed peer loses no flushed row), else published."""
        if self._fd is not None:
            try:
                # A disk that fills up mid-frame writes part of it and says so only by the count:
                # a short write is a failure too (the reader drops a cut last frame).
                if os.write(self._fd, frame) == len(frame):
                    return
                self.spool_error = "No space left on device (short write)"
            except OSError as exc:  # a full disk: publish from now on, and say so in the result
                self.spool_error = exc.strerror or type(exc).__name__
            os.close(self._fd)
            self._fd = None
        if self.put is None:
            return
        with self._lock:
            if self._held or self.away():
                self._hold(frame)
                if not self.away():
                    self._release_locked()
                return
            now = time.monotonic()
            self._recent.append((now, frame))
            while self._recent and self._recent[0][0] < now - RECENT_S:
                self._recent.popleft()
        self.put(frame)

    def _hold(self, frame: bytes) -> None:
        if not self._held:  # it just went: what was sent shortly before may be lost with its link
            self._hold_recent()
        if self._held_bytes + len(frame) <= HOLD_BYTES:
            self._held.append(frame)
            self._held_bytes += len(frame)

    @property
    def held(self) -> int:
        """Frames held for an orchestrator that is away."""
        return len(self._held)

    def release(self) -> None:
        """Publish what was held, in order, if the orchestrator is back; and, after an absence that
        began with no write (the peer's loop had ended), the frames of the RECENT_S before it."""
        with self._lock:
            if self.away():
                if not self._held and self._recent:
                    self._hold_recent()
            elif self._held:
                self._release_locked()

    def _hold_recent(self) -> None:
        for _, old in self._recent:
            self._held.append(old)
            self._held_bytes += len(old)
        self._recent.clear()

    def _release_locked(self) -> None:
        assert self.put is not None
        now = time.monotonic()
        while self._held:
            frame = self._held.popleft()
            self._held_bytes -= len(frame)
            self.put(frame)
            self._recent.append((now, frame))  # on a new link, which may go the same way

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class Recorder:
    """The per-step columns of one site (:data:`network.wire.control.STREAM_COLUMNS`), buffered.

    Row k of the run lives at buffer index :meth:`slot` (k) until the next :meth:`flush`;
    ``base`` is the run step of buffer row 0. Row 0 is the initial state (``init``; None
    for a user who joins later: its first row is set when it joins). The physical columns
    are NaN where the site has no state (before it joined, after it left). ``used_step``
    has shape (rows, N): the step of each other site's state used in the update producing
    the row (-1: none yet, not taken, and the site's own column). ``others``: the senders
    of the current update, in the order the inbox returns them (peer.process.loops.Site
    sets it at every membership change). ``steps_done``: the last row recorded.
    """

    def __init__(
        self,
        n_steps: int,
        n_users: int,
        index: int,
        init: tuple[float, float, float, float] | None,
        sink: RowSink | None = None,
    ):
        self.index = index
        self.n_steps = n_steps
        self.n_users = n_users
        self.sink = sink or RowSink(None, None)
        self.columns: dict[str, np.ndarray] = {
            name: _empty(dtype, n_users if name == "used_step" else None) for name, dtype, _ in STREAM_COLUMNS
        }
        c = self.columns
        self.x_device, self.v_device, self.x_copy, self.v_copy = c["x_device"], c["v_device"], c["x_copy"], c["v_copy"]
        self.f_coupling, self.f_coordination, self.f_human = c["f_coupling"], c["f_coordination"], c["f_human"]
        self.used_step, self.t_ns = c["used_step"], c["t_ns"]
        self.work_ns, self.lateness_ns = c["work_ns"], c["lateness_ns"]
        self.others = [j for j in range(n_users) if j != index]
        self.base = 0  # run step of buffer row 0
        self.sent_rows = 0  # rows 0 … sent_rows-1 are with the sink
        self.steps_done = 0
        self.next_flush = self.sink.every  # the loop flushes once steps_done reaches it
        self.complete = False  # the site left: every later row counts as done (and stays NaN)
        if init is not None:
            self.first_row(0, init)

    @property
    def steps_counted(self) -> int:
        """The steps this site has done, as reported: every one once it has left."""
        return self.n_steps if self.complete else self.steps_done

    def slot(self, k: int) -> int:
        """The buffer index of run row k (flushing first if the buffer is full). Every row the site
        records, even an empty one, goes through here, so rows base … steps_done are in the buffer."""
        r = k - self.base
        if r >= BUFFER_ROWS:
            self.flush()
            r = k - self.base
        return r

    def first_row(self, k: int, state) -> None:
        """Row k is the site's initial state (step 0, or its join): the state, no forces."""
        r = self.slot(k)
        self.x_device[r], self.v_device[r], self.x_copy[r], self.v_copy[r] = state
        self.f_coupling[r] = self.f_coordination[r] = self.f_human[r] = 0.0

    def flush(self) -> None:
        """Hand rows sent_rows … steps_done to the sink in chunks of at most ROWS_CHUNK, then reuse
        the buffer; never raises (the rows must never cost the run)."""
        end = self.steps_done + 1
        start = self.sent_rows
        try:
            while start < end:
                stop = min(end, start + ROWS_CHUNK)
                a, b = start - self.base, stop - self.base
                self.sink.write(rows_message(self.index, start, {n: self.columns[n][a:b] for n in STREAM_FIELDS}))
                start = stop
        except Exception:  # noqa: BLE001 — a closing session: the rows stay for the next flush
            pass
        self.sent_rows = start
        used = end - self.base  # buffer rows in use
        keep = end - start  # what the sink did not take (rare) moves to the front
        if keep:
            for col in self.columns.values():
                col[:keep] = col[start - self.base : end - self.base]
        for name, dtype, _ in STREAM_COLUMNS:  # the rows to come start empty (NaN: no state; -1: no step)
            self.columns[name][keep:used] = np.nan if dtype == "f8" else (-1 if name == "used_step" else 0)
        self.base = start
        self.next_flush = self.steps_done + self.sink.every
