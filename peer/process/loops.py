"""The peer's two loops around one site's update: realtime (the wall clock) and lockstep (virtual time).

:class:`Site` is one user site as the loop sees it: the model's parameters and state, the
inbox of neighbour states, the recorder, and the state publisher. Its :meth:`Site.update`
is the same in both loops; the loops differ only in when an update may run:

* realtime: update k at ``start_ns + k·T`` on the peer clock; whatever arrived by then is used;
* lockstep: as soon as every neighbour state the seeded shim makes usable at k has arrived.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from network.shim.inbox import Inbox
from network.wire import control as proto
from network.wire.codec import encode_state
from network.wire.timebase import now_ns
from peer.model.couplers import neighbour_mean
from peer.model.dynamics import SiteState, step
from peer.model.params import SiteParams
from peer.process.clock import RealtimeClock
from peer.process.link import PeerLink
from peer.process.recorder import ROWS_EVERY, Recorder, RowStreamer

STATUS_HZ = 10.0
# After the last update, the neighbours' last states are still on their way: count them too.
TAIL_S = 0.1


class Site:
    """One site's update: newest usable neighbour states, one model step, publish, record."""

    def __init__(
        self,
        *,
        run_id: str,
        index: int,
        params: SiteParams,
        init: tuple[float, float, float, float],
        integrator: str,
        inbox: Inbox,
        recorder: Recorder,
        publish: Callable[[bytes], Any],
        raise_at: int | None = None,
    ):
        self.run_id = run_id
        self.index = index
        self.params = params
        self.state = SiteState(*init)
        self.integrator = integrator
        self.inbox = inbox
        self.rec = recorder
        self._publish = publish
        self._raise_at = raise_at  # fault injection (tests): an exception at this update
        self.sent = 0
        self.received = 0

    def publish(self, k: int, t: int) -> None:
        self._publish(encode_state(self.run_id, self.index, k, self.state.x_copy, self.state.v_copy, t))
        self.sent += 1

    def accept(self, sample, arrival_ns: int) -> None:
        """One sample of the state FIFO to the inbox, unless it is the local WAKE poke."""
        payload = sample.payload.to_bytes()
        if payload != proto.WAKE:
            self.received += 1
            self.inbox.deliver(payload, arrival_ns)

    def drain(self, try_recv, arrival_ns: int) -> None:
        """Every sample queued in the state FIFO to the inbox, without blocking."""
        sample = try_recv()
        while sample is not None:
            self.accept(sample, arrival_ns)
            sample = try_recv()

    def update(self, k: int, t: int) -> None:
        """The update producing state k, started at ``t`` (peer clock, ns)."""
        if k == self._raise_at:
            raise RuntimeError(f"injected fault at step {k}")
        rec = self.rec
        steps, xs, vs = self.inbox.take(k)
        s, f = step(self.params, self.state, neighbour_mean(xs), neighbour_mean(vs), self.integrator)
        self.state = s
        self.publish(k, t)
        rec.x_device[k], rec.v_device[k], rec.x_copy[k], rec.v_copy[k] = s
        rec.f_coupling[k], rec.f_coordination[k] = f
        row = rec.used_step[k]
        for j, used in zip(rec.others, steps, strict=True):
            row[j] = used
        rec.t_ns[k] = t
        rec.steps_done = k


def run_realtime(
    site: Site,
    link: PeerLink,
    streamer: RowStreamer,
    clock: RealtimeClock,
    n_steps: int,
    rate_hz: float,
    orphaned: Callable[[], bool],
) -> np.ndarray:
    """Updates 1 … n_steps at their deadlines; returns the lateness [ns] of each update done."""
    status_every = max(1, int(round(rate_hz / STATUS_HZ)))
    sig, rec, try_recv = link.signals, site.rec, link.try_recv
    t0 = clock.wait(0)
    rec.t_ns[0] = t0
    site.publish(0, t0)
    start, period = clock.start_ns, clock.period_ns
    for k in range(1, n_steps + 1):
        t = clock.wait(k)  # never before the deadline
        site.drain(try_recv, start + k * period)  # arrived by this update's deadline (integer ns, as the Inbox's)
        site.update(k, t)
        rec.work_ns[k] = now_ns() - t
        if k % status_every == 0:
            if sig.stop_requested or orphaned():
                break
            late = clock.lateness_ns[max(1, k - status_every + 1) : k + 1]
            link.status(**progress(site, link, clock.misses), late_us_max=float(late.max()) / 1000.0)
        elif sig.stop_requested:
            break
        if k % ROWS_EVERY == 0:
            streamer.stream()
    time.sleep(TAIL_S)
    site.drain(try_recv, min(now_ns(), start + (rec.steps_done + 1) * period))  # as arrived by the next tick
    return clock.lateness_ns[1 : rec.steps_done + 1]


def run_lockstep(
    site: Site, link: PeerLink, streamer: RowStreamer, n_steps: int, orphaned: Callable[[], bool]
) -> np.ndarray:
    """Updates 1 … n_steps, each as soon as its inputs are in; returns no lateness (virtual time)."""
    sig, rec = link.signals, site.rec
    try_recv, recv, missing = link.try_recv, link.recv, site.inbox.missing
    t_status = time.monotonic()
    site.publish(0, now_ns())
    for k in range(1, n_steps + 1):
        site.drain(try_recv, 0)  # everything queued, without blocking
        while missing(k):  # a needed state is still on its way: block for it
            if sig.stop_requested or orphaned():
                break
            site.accept(recv(), 0)  # woken by a state, a WAKE poke, or a signal
        if sig.stop_requested or orphaned():
            break
        t = now_ns()
        site.update(k, t)
        rec.work_ns[k] = now_ns() - t
        if k % ROWS_EVERY == 0:
            streamer.stream()
        if (k & 63) == 0 and time.monotonic() - t_status > 1.0 / STATUS_HZ:
            t_status = time.monotonic()
            link.status(**progress(site, link, 0))
    return np.zeros(0, dtype=np.int64)


def progress(site: Site, link: PeerLink, misses: int) -> dict[str, Any]:
    """The progress fields of a status message."""
    return {
        "step": site.rec.steps_done,
        "n_steps": site.rec.n_steps,
        "misses": misses,
        "sent": site.sent,
        "received": site.received,
        "seen": link.peers_seen(),
        "gone": link.signals.gone(),
    }
