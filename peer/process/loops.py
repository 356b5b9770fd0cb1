"""The peer's two loops around one site's update: realtime (the wall clock) and lockstep (virtual time).

:class:`Site` is one user site as the loop sees it: the model's parameters and state, the
inbox of neighbour states, the recorder, and the state publisher. Its :meth:`Site.update`
is the same in both loops; the loops differ only in when an update may run:

* realtime: update k at ``start_ns + k·T`` on the peer clock; whatever arrived by then is used;
* lockstep: as soon as every neighbour state the seeded shim makes usable at k has arrived.

Membership (peer.model.membership) and everything else that is not the plain update goes
through :meth:`Site.prepare` and :meth:`Site.slow_update`, taken only when the step reaches
``site.next_event`` (one integer comparison per update): a join, a leave, a peer declared
dead, a joiner not yet heard from, an injected fault. Between events :meth:`Site.update` is
the lean path: take, step, publish, record.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Callable

from haptic_coop.network.shim.inbox import Inbox
from haptic_coop.network.shim.schedule import constant_link
from haptic_coop.network.wire import control as proto
from haptic_coop.network.wire.codec import MAX_BATCH, StateMessage, encode_batch, encode_state, encode_vector
from haptic_coop.network.wire.timebase import now_ns
from haptic_coop.peer.model.divergence import DIVERGED_M, diverged
from haptic_coop.peer.model.dynamics import SiteState
from haptic_coop.peer.model.membership import IDLE, UPDATE, View, membership
from haptic_coop.peer.model.params import users_of
from haptic_coop.peer.model.site import SiteModel
from haptic_coop.peer.process.clock import RealtimeClock
from haptic_coop.peer.process.link import TICK_S, PeerLink
from haptic_coop.peer.process.recorder import Recorder

if TYPE_CHECKING:  # a peer with the model's device never imports peer.device
    from haptic_coop.peer.device.driver import Reading
    from haptic_coop.peer.device.safety import SafeDevice

STATUS_HZ = 10.0
WAKE = proto.WAKE
TICK_NS = int(TICK_S * 1e9)
NOT_RUNNING_NS = 5 * TICK_NS  # no wake for this long while blocked: the process was not running
# After the last update, the neighbours' last states are still on their way: count them too.
TAIL_S = 0.1


def batch_limit(cfg: dict, index: int) -> int:
    """How many of its states site ``index`` may send in one batch in lockstep: the shortest usable
    offset [steps] of its outgoing links if every one is constant (network.shim.schedule.constant_link),
    at most MAX_BATCH; 1 (every state alone) if any link varies (jitter, loss, a schedule …)."""
    n = len(users_of(cfg))
    rate_hz = float(cfg["rate_hz"])
    offsets = []
    for j in range(n):
        if j != index:
            link = constant_link(cfg["network"], index, j, rate_hz)
            if link is None:
                return 1
            offsets.append(link[0])
    return max(1, min(min(offsets, default=1), MAX_BATCH))


class Site:
    """One site's update: newest usable neighbour states, one model step, publish, record.

    ``cfg``: the resolved config; ``lockstep``: the clock (it decides the step from which a
    dead peer is dropped: lockstep, the first step needing a state it never sent; realtime,
    the first update after the notice). ``dropped``: {peer: first update without it}, the
    unplanned leaves this site applied (reported in its result: the replay follows them).
    """

    def __init__(
        self,
        *,
        run_id: str,
        index: int,
        cfg: dict,
        inbox: Inbox,
        recorder: Recorder,
        publish: Callable[[bytes], Any],
        lockstep: bool,
        raise_at: int | None = None,
        device: SafeDevice | None = None,
    ):
        self.run_id = run_id
        self.index = index
        self.cfg = cfg
        self.membership = membership(cfg)
        n = len(users_of(cfg))
        self.device = device
        self.reading: Reading | None = None  # the device's, read at the start of the update
        sensed = None if device is None else self._sensed
        # the state and the step: the reference's own code (a read device: its input, as the trace's rows are there)
        self.model = SiteModel(cfg, index, self.membership, sensed)
        self._model_update = self.model.update
        if device is not None:  # read, update, command in one tick (peer.device; docs/devices.md)
            self.update = self._device_update  # type: ignore[method-assign]
            self.slow_update = self._device_slow_update  # type: ignore[method-assign]
        self.inbox = inbox
        self.rec = recorder
        self._publish = publish
        self.lockstep = lockstep
        self._senders: tuple[int, ...] = tuple(s for s in range(n) if s != index)
        self.view = View(UPDATE, self._senders, n)
        self.next_event = 1  # the first update goes through prepare()
        self._gone_flag = False
        self.dropped: dict[int, int] = {}
        self.finished = False  # this site has left: the loop ends
        self._raise_at = raise_at  # fault injection (tests): an exception at this update
        self.sent = 0
        self.received = 0  # states that came in (a batch counts its parts)
        # Lockstep pipelining: with every outgoing link d >= 2 steps long, a neighbour needs state k
        # only at its step k + d, so up to d states (and at most MAX_BATCH) may go out in one put.
        self.batch_max = batch_limit(cfg, index) if lockstep else 1
        self._outbox: list[bytes] = []
        self.batches = 0  # batches sent
        self.diverged_at: int | None = None  # the update whose state left the finite range (peer.model.divergence)
        self._vector = self.model.per_receiver  # a pair per receiver: version 3
        self._own = self.model.stateful  # the message is the scheme's, not the copy state

    @property
    def state(self) -> SiteState:
        """The site's (x_HD, ẋ_HD, x_O, ẋ_O) after its last update (the model's)."""
        return self.model.state

    def publish(self, k: int, t: int) -> None:
        """State k to the neighbours: at once, or (lockstep, batch_max > 1) into the outbox,
        which goes out as one batch when it holds batch_max states or the loop must wait."""
        if self._vector:
            payload = encode_vector(self.run_id, self.index, k, self.model.message(), t)
        elif self._own:
            x, v = self.model.message()
            payload = encode_state(self.run_id, self.index, k, x, v, t)
        else:
            state = self.model.state
            payload = encode_state(self.run_id, self.index, k, state.x_copy, state.v_copy, t)
        self.sent += 1
        if self.batch_max == 1:
            self._publish(payload)
            return
        out = self._outbox
        out.append(payload)
        if len(out) >= self.batch_max:
            self.flush_states()

    def holds_states(self) -> bool:
        """States wait in the outbox (lockstep pipelining)."""
        return bool(self._outbox)

    def flush_states(self) -> None:
        """Send what the outbox holds (one put: a batch, or the one state alone)."""
        out = self._outbox
        if out:
            self._publish(out[0] if len(out) == 1 else encode_batch(out))
            self.batches += len(out) > 1
            out.clear()

    def accept(self, sample, arrival_ns: int) -> list[StateMessage] | None:
        """One sample of the state FIFO (a state or a batch of them) to the inbox: the states of
        this run it carried; None if it was the local WAKE poke."""
        payload = sample.payload.to_bytes()
        if payload == WAKE:
            return None
        n_parts, msgs = self.inbox.deliver_all(payload, arrival_ns)
        self.received += n_parts
        return msgs

    def drain(self, try_recv, arrival_ns: int) -> None:
        """Every sample queued in the state FIFO to the inbox, without blocking."""
        sample = try_recv()
        while sample is not None:
            self.accept(sample, arrival_ns)
            sample = try_recv()

    # ------------------------------------------------------------ the lean path

    def update(self, k: int, t: int) -> None:
        """The update producing state k, started at ``t`` (peer clock, ns), between events."""
        rec = self.rec
        steps, xs, vs = self.inbox.take(k)
        f = self._model_update(k, steps, xs, vs)
        s = self.model.state
        self.publish(k, t)
        r = rec.slot(k)
        rec.x_device[r], rec.v_device[r], rec.x_copy[r], rec.v_copy[r] = s
        rec.f_coupling[r], rec.f_coordination[r], rec.f_human[r] = f
        row = rec.used_step[r]
        for j, used in zip(rec.others, steps, strict=True):
            row[j] = used
        rec.t_ns[r] = t
        rec.steps_done = k
        if not (-DIVERGED_M < s.x_copy < DIVERGED_M and -DIVERGED_M < s.x_device < DIVERGED_M):
            self.diverged_at = k  # (peer.model.divergence.diverged, inlined: this is the 1 kHz path)

    # ------------------------------------------------------------ events

    def on_gone(self, peer: int) -> None:
        """A Zenoh callback thread: ``peer`` died. The inbox stops taking its messages first, then
        the loop is sent through :meth:`prepare` (which drops it) at its next update or wait."""
        self.inbox.mark_gone(peer)
        self._gone_flag = True
        self.next_event = 0

    def _set_next(self, k: int) -> None:
        # A notice that came while prepare() ran must not be overwritten (on_gone sets the flag first).
        self.next_event = k
        if self._gone_flag:
            self.next_event = 0

    def prepare(self, k: int) -> None:
        """Before update k (and again if a peer is declared dead while k waits): apply dead peers,
        the membership view of step k (whom to take states from), and when to come back."""
        self._gone_flag = False
        for j in self.inbox.gone():
            if j not in self.dropped:
                # lockstep: run every step that has the dead peer's states; realtime: drop it now
                self.dropped[j] = self.inbox.first_missing(j, k) if self.lockstep else k
                self.membership = self.membership.with_drops({(self.index, j): self.dropped[j]})
        mem = self.membership
        if mem.finished(self.index, k):
            self.finished = True
            return
        view = self.view = mem.view(self.index, k)
        # Idle in lockstep: wait for nothing; in realtime: keep taking what comes (the inbox stays short).
        senders = () if view.kind == IDLE and self.lockstep else view.senders
        if senders != self._senders:
            self.inbox.set_live(senders)
            self.rec.others = list(senders)
            self._senders = senders
        nxt = mem.next_change(self.index, k)
        if self._raise_at is not None and self._raise_at > k:
            nxt = min(nxt, self._raise_at)
        self._set_next(nxt if view.kind == UPDATE and senders else k + 1)

    def slow_update(self, k: int, t: int) -> None:
        """Update k as :meth:`prepare` set it up: idle, a join (the initial state from the held
        states), or an update with only the held senders (a joiner not heard from yet) or none."""
        if k == self._raise_at:
            raise RuntimeError(f"injected fault at step {k}")
        view, rec = self.view, self.rec
        if view.kind == IDLE:
            if view.senders:
                self.inbox.take(k)
            rec.slot(k)  # an empty row (no state), but in the buffer like every other
            rec.steps_done = k
            return
        steps, xs, vs = self.inbox.take(k)
        forces, every = self.model.advance(k, view, steps, xs, vs)
        self.publish(k, t)
        if forces is None:  # a join: the initial state from the held states
            rec.first_row(k, self.model.state)
            self._record(k, t, steps)
            return
        r = rec.slot(k)
        state = self.model.state
        rec.x_device[r], rec.v_device[r], rec.x_copy[r], rec.v_copy[r] = state
        rec.f_coupling[r], rec.f_coordination[r], rec.f_human[r] = forces
        self._record(k, t, steps)
        if diverged(state.x_device, state.x_copy):
            self.diverged_at = k
        if not every:  # some sender not held yet (a joiner not heard from): back here next update
            self._set_next(k + 1)

    # ------------------------------------------------------------ a device that is read

    def _sensed(self, k: int) -> tuple[float, float]:
        r = self.reading
        assert r is not None
        return r.position_m, r.velocity_m_s

    def _device_update(self, k: int, t: int) -> None:
        """:meth:`update` with the device read first and the coupler force (its −F_VC) commanded last."""
        assert self.device is not None
        self.reading = self.device.read()
        Site.update(self, k, t)
        self._command(k)

    def _device_slow_update(self, k: int, t: int) -> None:
        assert self.device is not None
        self.reading = self.device.read()
        Site.slow_update(self, k, t)
        self._command(k)

    def _command(self, k: int) -> None:
        assert self.device is not None and self.reading is not None
        r, c = self.rec.slot(k), self.rec.columns
        f_vc = self.rec.f_coupling[r]
        commanded = self.device.command(-f_vc if f_vc == f_vc else 0.0)  # F_VC pulls the device back (eq. 1)
        c["device_seq"][r], c["device_t_ns"][r] = self.reading.sequence, self.reading.time_ns
        c["f_commanded"][r], c["f_applied"][r] = commanded, self.reading.force_n

    def drops_in_run(self) -> dict[str, int]:
        """``dropped`` as reported (status, trace stats): {peer: first update without it}, inside the run only
        (a dead peer whose states lasted to the end was never dropped)."""
        return {str(j): f for j, f in self.dropped.items() if f <= self.rec.n_steps}

    def _record(self, k: int, t: int, steps: list[int]) -> None:
        rec = self.rec
        r = rec.slot(k)
        row = rec.used_step[r]
        for j, used in zip(rec.others, steps, strict=True):
            row[j] = used
        rec.t_ns[r] = t
        rec.steps_done = k

    def leave(self) -> None:
        """This site has left: its rows so far go out; the remaining ones count as done (NaN: no state)."""
        self.rec.flush()
        self.rec.complete = True


def run_realtime(
    site: Site, link: PeerLink, clock: RealtimeClock, n_steps: int, rate_hz: float, orphaned: Callable[[], bool]
) -> None:
    """Updates 1 … n_steps at their deadlines; each row records how late its update started."""
    status_every = max(1, int(round(rate_hz / STATUS_HZ)))
    sig, rec, try_recv = link.signals, site.rec, link.try_recv
    t0 = clock.wait(0)
    rec.t_ns[rec.slot(0)] = t0
    if site.membership.has_state(site.index, 0):
        site.publish(0, t0)
    start, period = clock.start_ns, clock.period_ns
    late_max = 0
    for k in range(1, n_steps + 1):
        t = clock.wait(k)  # never before the deadline
        site.drain(try_recv, start + k * period)  # arrived by this update's deadline (integer ns, as the Inbox's)
        if k >= site.next_event:
            site.prepare(k)
            if site.finished:
                break
            site.slow_update(k, t)
        else:
            site.update(k, t)
        r = rec.slot(k)
        rec.work_ns[r] = now_ns() - t
        if site.diverged_at is not None:
            break
        late = rec.lateness_ns[r] = clock.late_ns
        if late > late_max:
            late_max = late
        if k % status_every == 0:
            if sig.stop_requested or orphaned():
                break
            link.status(**progress(site, link, clock.misses), late_us_max=late_max / 1000.0)
            late_max = 0
        elif sig.stop_requested:
            break
        if k >= rec.next_flush:
            rec.flush()
    if site.finished:
        link.stop_listening()  # left: nothing more to hear (an unread queue would hold the senders back)
        site.leave()
        return
    time.sleep(TAIL_S)
    site.drain(try_recv, min(now_ns(), start + (rec.steps_done + 1) * period))  # as arrived by the next tick


def run_lockstep(
    site: Site,
    link: PeerLink,
    n_steps: int,
    orphaned: Callable[[], bool],
    blocked_ns: list[int] | None = None,
) -> None:
    """Updates 1 … n_steps, each as soon as its inputs are in (virtual time: no lateness).

    The loop thread is woken at least every TICK_S while it blocks (PeerLink.start_ticker)
    and then sends its status with ``waiting_for``, so the orchestrator sees who waits for
    whom; ``blocked_ns`` (one entry per user, if given) accumulates, per neighbour, how long
    this peer was blocked for its state (:func:`block_for_inputs`).
    """
    sig, rec = link.signals, site.rec
    blocked = blocked_ns if blocked_ns is not None else [0] * link.n_users
    last_status = [time.monotonic()]
    if site.membership.has_state(site.index, 0):
        site.publish(0, now_ns())
    stop = False
    for k in range(1, n_steps + 1):
        slow = False
        while True:  # until every input of k is in and no notice came meanwhile
            if k >= site.next_event:
                slow = True
                site.prepare(k)
                if site.finished:
                    break
            stop = not block_for_inputs(site, link, k, orphaned, blocked, last_status)
            if k < site.next_event or stop:
                break
        if site.finished or stop or sig.stop_requested:
            break
        t = now_ns()
        if slow:
            site.slow_update(k, t)
        else:
            site.update(k, t)
        rec.work_ns[rec.slot(k)] = now_ns() - t
        if site.diverged_at is not None:
            break
        if k >= rec.next_flush:
            rec.flush()
        if (k & 7) == 0 and time.monotonic() - last_status[0] > 1.0 / STATUS_HZ:
            last_status[0] = time.monotonic()
            if orphaned():  # (blocked waits check it too; between them, ~10 times a second is enough)
                break
            link.status(**progress(site, link, 0))
    site.flush_states()  # the last states (the neighbours still need them)
    if site.finished:
        link.stop_listening()
        site.leave()


def block_for_inputs(
    site: Site, link: PeerLink, k: int, orphaned: Callable[[], bool], blocked: list[int], last_status: list[float]
) -> bool:
    """Block until every input of update k is in (or k reaches the next membership event),
    sending the status with ``waiting_for`` ~10 times a second meanwhile (at the ticker's
    wakes); False if told to stop or orphaned. ``last_status[0]``: when the last status went [monotonic s], updated.

    ``blocked[j]`` grows by how long this step waited for neighbour j's state, until it came
    in. A wake later than NOT_RUNNING_NS after the previous one (the ticker pokes every
    TICK_S) means this process was not running (stopped, or starved of the CPU): that time
    is not counted, or a peer stopped while it blocked would blame the neighbours it stopped.
    (The sender's ``send_ns`` would not do: a sender stopped between encoding a state and
    its transmission sent it "early", and its wait would be blamed on the next in the chain.)
    A state re-checks only its own sender (O(1)); a wake that is not a state (a neighbour
    declared gone) re-checks all. The state FIFO is read only while an input is missing, one
    recv() per sample, as a bare loop reads it (a try_recv() that finds nothing costs a trip
    through Zenoh every step); only a peer holding batched states drains first, so that a
    state already here does not make it flush early."""
    inbox = site.inbox
    missing = inbox.missing(k)
    if not missing:
        return True
    sig, recv, is_missing, accept = link.signals, link.recv, inbox.is_missing, site.accept
    if sig.stop_requested:  # (orphaning is checked at the next non-state wake: the ticker's, within TICK_S)
        return False
    if site.holds_states():  # what is queued first: a needed state already here saves flushing early
        site.drain(link.try_recv, 0)
        missing = inbox.missing(k)
        if not missing:
            return True
    site.flush_states()  # everything computed so far goes out before this peer waits (no deadlock)
    waiting = set(missing)
    t_block = t_prev = now_ns()
    while waiting and k < site.next_event:  # a needed state is still on its way: block for it
        sample = recv()  # woken by a state, a WAKE poke (the ticker every TICK_S, a signal, ctl/stop)
        t = now_ns()
        if t - t_prev > NOT_RUNNING_NS:
            t_block += t - t_prev - TICK_NS
        t_prev = t
        msgs = accept(sample, 0)
        if msgs is None:  # the WAKE poke
            if sig.stop_requested or orphaned():
                return False
            still = set(inbox.missing(k))
            for j in waiting - still:
                blocked[j] += max(0, t - t_block)
            waiting = still
            if time.monotonic() - last_status[0] > 1.0 / STATUS_HZ:
                last_status[0] = time.monotonic()
                link.status(**progress(site, link, 0), waiting_for=sorted(waiting))
            continue
        for msg in msgs:
            if msg.sender in waiting and not is_missing(msg.sender, k):
                waiting.discard(msg.sender)
                blocked[msg.sender] += max(0, t - t_block)
    return True


def progress(site: Site, link: PeerLink, misses: int) -> dict[str, Any]:
    """The progress fields of a status message, with the copy's newest state (none once the site has left)."""
    state = None if site.finished else site.state
    return {
        "step": site.rec.steps_counted,
        "n_steps": site.rec.n_steps,
        "misses": misses,
        "sent": site.sent,
        "received": site.received,
        "seen": link.peers_seen(),
        "gone": link.signals.gone(),
        "dropped": site.drops_in_run(),
        "x_copy": None if state is None else state.x_copy,  # x_O [m]; NaN (no state yet) travels as null
        "v_copy": None if state is None else state.v_copy,  # ẋ_O [m/s]
    }
