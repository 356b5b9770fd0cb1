"""The receiver side of the shim: one peer's inbox of neighbour states. Pure, thread-safe, no Zenoh.

The transport (Zenoh, reliable) delivers every state message once; the shim is applied
here, at the receiver, from the same seeded :func:`network.shim.link_schedule` the
reference simulator uses. :meth:`Inbox.deliver` (the subscriber thread) decodes and
validates a payload, drops shim-lost messages and keeps the others pending until their
usable step; :meth:`Inbox.take` (the 1 kHz loop) returns, per neighbour, the newest
message with usable_step <= k. A copy the shim corrupts is corrupted for real: the
receiver flips the bit the schedule names in the payload it got and decodes that, and
the wire format's CRC-32 rejects it (counted ``corrupted``, never used).

Clocks:

* lockstep (``start_ns=None``): steps are virtual; the peer delivers until
  :meth:`missing` is empty, then :meth:`take`. Given every message, ``take(k)`` returns
  exactly ``used_steps(link_schedule(...))[k]`` for every neighbour. Realised delay is
  the drawn one and nothing is late.
* realtime: update k runs at ``start_ns + k·T`` (integer ns, T = round(1e9 / rate_hz)).
  A message usable at step u that arrives
  after ``start_ns + u·T`` is *late by transport*; it is used at the first update after
  its arrival if it is still the newest. Its *realised* delay is
  ``max(drawn, arrival − send)``: the drawn delay plus whatever the real transport added
  beyond it (a transport faster than the drawn delay is hidden by the shim's wait).

Counters per incoming link (see :meth:`link_stats`): sent (distinct valid messages the
transport brought), lost (by the shim: no copy arrives, by its loss model or a full queue),
delivered = sent − lost, duplicated (the shim's second copy reached the receiver: seen
and discarded), corrupted (copies that arrived with a flipped bit, caught by the
checksum; corrupt_undetected counts any the checksum let through, dropped all the same:
a CRC-32 makes it 0), reordered (copies that skipped the delay, netem's reorder), overlimit
(messages dropped at a full queue, netem's limit; included in lost), stale (delivered but
never used, because a newer one was already usable — reordering), late_by_transport,
rejected (bad step, or a transport-level repeat of a message already seen), gone (the
sender was declared dead: :meth:`mark_gone`), after_gone (its messages dropped after that).

Membership (peer.model.membership): :meth:`take` and :meth:`missing` cover the *live*
senders only (:meth:`set_live`, all by default); a sender that joins late sends nothing
before its join step (``first_steps``, :func:`sent_from`), so nothing earlier is waited for;
a dead sender is dropped by the peer from a step it chooses (:meth:`first_missing`: the
first step that needs a state of it that never came).
Payloads that cannot be attributed to a link (undecodable, foreign run, sender out of
range or equal to the receiver) go to :meth:`rejected` by reason; link-attributable
rejections are counted there too. Nothing rejected is ever used, and nothing raises.
"""

from __future__ import annotations

import heapq
import threading
from collections import Counter
from dataclasses import replace
from typing import Any, Mapping

import numpy as np

from haptic_coop.network.shim.schedule import NEVER, LinkSchedule, constant_link, link_schedule, used_steps
from haptic_coop.network.wire.codec import (
    BATCH_TAG,
    MAX_SIZE,
    MAX_VECTOR_SIZE,
    CodecError,
    StateMessage,
    decode_state,
    split_batch,
)


def flip_bit(payload: bytes, u32: int) -> bytes:
    """``payload`` with one bit flipped: bit (u32 · 8·len) >> 32 of it, counting from the first
    byte's least significant bit (sch_netem.c flips ``1 << below(8)`` of byte ``below(len)``)."""
    bit = (int(u32) * 8 * len(payload)) >> 32
    out = bytearray(payload)
    out[bit >> 3] ^= 1 << (bit & 7)
    return bytes(out)


def sent_from(sched: LinkSchedule, first_step: int) -> LinkSchedule:
    """``sched`` for a sender whose first state is step ``first_step`` (a late joiner): earlier
    messages are never sent, so never usable. Unchanged for ``first_step`` <= 0."""
    if first_step <= 0:
        return sched
    usable = sched.usable_step.copy()
    usable[: min(first_step, len(usable))] = NEVER
    return replace(sched, usable_step=usable)


class DelayStats:
    """Realised delays of one link in bounded memory: exact count, mean and standard deviation
    (running sums), and percentiles to the microsecond (a count per µs value: the spread of a
    link's delays, not the run's length, sets its size)."""

    __slots__ = ("n", "total", "total_sq", "counts")

    def __init__(self) -> None:
        self.n = 0
        self.total = 0.0
        self.total_sq = 0.0
        self.counts: Counter[int] = Counter()

    def add(self, delay_ms: float) -> None:
        if delay_ms != delay_ms:  # NaN: no copy was usable
            return
        self.n += 1
        self.total += delay_ms
        self.total_sq += delay_ms * delay_ms
        self.counts[int(round(delay_ms * 1000.0))] += 1

    def add_many(self, delay_ms: float, count: int) -> None:
        """``count`` delays of ``delay_ms`` each (a constant link's, in lockstep)."""
        if delay_ms != delay_ms or count <= 0:
            return
        self.n += count
        self.total += delay_ms * count
        self.total_sq += delay_ms * delay_ms * count
        self.counts[int(round(delay_ms * 1000.0))] += count

    def mean(self) -> float | None:
        return self.total / self.n if self.n else None

    def std(self) -> float | None:
        if not self.n:
            return None
        mean = self.total / self.n
        return float(np.sqrt(max(0.0, self.total_sq / self.n - mean * mean)))

    def percentile(self, q: float) -> float | None:
        """numpy's linear percentile of the delays rounded to 1 µs [ms]."""
        if not self.n:
            return None
        values = sorted(self.counts)
        cum = np.cumsum([self.counts[v] for v in values])
        rank = q / 100.0 * (self.n - 1)
        lo, hi = int(np.floor(rank)), int(np.ceil(rank))
        v_lo = values[int(np.searchsorted(cum, lo, side="right"))]
        v_hi = values[int(np.searchsorted(cum, hi, side="right"))]
        return (v_lo + (v_hi - v_lo) * (rank - lo)) / 1000.0


class _Link:
    """Per-sender state. Mutated only under the inbox lock.

    A link whose every message has the same fate (:func:`network.shim.schedule.constant_link`,
    the common case) keeps no per-message arrays: message m is usable at m + ``offset``.
    Otherwise the schedule's arrays (numpy, whole run) answer per message. Arrivals: the
    transport brings one sender's messages in order, so ``floor`` (every step below it has
    arrived) plus the few ``above`` it that came out of order (forged or repeated ones) say
    exactly which have arrived, in memory that does not grow with the run.
    """

    __slots__ = (
        "src",
        "offset",
        "const_delay_ms",
        "first",
        "n_messages",
        "sched",
        "special",
        "expected",
        "floor",
        "above",
        "pending",
        "newest",
        "x",
        "v",
        "sent",
        "n_lost",
        "n_duplicated",
        "n_corrupted",
        "n_undetected",
        "n_reordered",
        "n_overlimit",
        "stale",
        "late",
        "rejected",
        "delays",
        "n_const_delays",
        "gone",
        "after_gone",
    )

    def __init__(self, src: int, sched, constant, n_steps: int, first: int, x0: float, v0: float):
        self.src = src
        self.n_messages = n_steps + 1
        self.first = max(0, int(first))  # a late joiner sends nothing before its first step
        self.offset: int | None = constant[0] if constant is not None else None
        self.const_delay_ms: float = constant[1] if constant is not None else float("nan")
        self.sched = sched  # None for a constant link
        self.special: np.ndarray = np.zeros(0, dtype=bool)  # per message: more than a delay (one lookup)
        self.expected: np.ndarray = np.zeros(0, dtype=np.int64)
        if sched is not None:
            bits = sched.corrupt_bits
            self.special = sched.lost | sched.duplicated | (sched.reordered > 0) | (bits >= 0).any(axis=1)
            self.expected = used_steps(sched, n_steps)
        self.floor = self.first
        self.above: set[int] = set()
        self.pending: list[tuple] = []  # heap of (usable, m, x, v, arrival_ns)
        self.newest, self.x, self.v = -1, x0, v0
        self.sent = self.n_lost = self.n_duplicated = self.stale = self.late = self.rejected = 0
        self.n_corrupted = self.n_undetected = self.n_reordered = self.n_overlimit = 0
        self.delays = DelayStats()
        self.n_const_delays = 0  # lockstep, constant link: messages whose delay (const_delay_ms) is not in delays yet
        self.gone = False  # the sender died: its later messages are dropped (the peer drops it from a step)
        self.after_gone = 0  # its messages that came after that (dropped)

    def arrived(self, m: int) -> bool:
        return m < self.floor or m in self.above

    def mark_arrived(self, m: int) -> None:
        if m == self.floor:
            self.floor += 1
            above = self.above
            while self.floor in above:
                above.discard(self.floor)
                self.floor += 1
        else:
            self.above.add(m)

    def missing_at(self, k: int) -> bool:
        """Whether the newest message usable at update k (as used_steps gives it) exists and has
        not arrived: lockstep waits for it. One call, as the blocking loop asks it of every state."""
        offset = self.offset
        if offset is None:
            m = int(self.expected[k])  # -1: none usable yet
        else:
            m = k - offset
            if m < self.first:
                return False
        return m >= 0 and m >= self.floor and m not in self.above


def period_ns(rate_hz: float) -> int:
    """The update period in integer ns: round(1e9 / rate_hz); the peer's clock uses the same."""
    return int(round(1e9 / float(rate_hz)))


class Inbox:
    """Neighbour states of peer ``receiver`` in one run (see the module docstring).

    run_id:       only messages of this run are accepted
    receiver:     this peer's index, 0 … n_users-1
    network_cfg:  the resolved ``network`` section (defaults, links, schedule, seed)
    rate_hz:      1/T
    n_steps:      updates in the run; messages carry steps 0 … n_steps
    start_ns:     step 0 on the peer clock (peer.process.clock.now_ns: monotonic, on the Unix epoch)
                  in realtime; None for lockstep
    initial:      (x_O0, v_O0) [m, m/s] used for a neighbour not heard from yet (step -1), or
                  {sender: its pair} (peer.model.site.inbox_terms: each sender's first message)
    first_steps:  {sender: its first step} for senders that join late (none before it is sent)
    slot:         None: the senders send version 2 messages (a scheme's broadcast (x_O, ẋ_O));
                  an int: version 3 ones, and this receiver takes the pair at ``slot`` of each
                  (network.wire.codec: a per-receiver scheme's messages, slot = receiver)
    """

    def __init__(
        self,
        run_id: str,
        receiver: int,
        n_users: int,
        network_cfg: Mapping[str, Any],
        rate_hz: float,
        n_steps: int,
        start_ns: int | None = None,
        initial: tuple[float, float] | Mapping[int, tuple[float, float]] = (0.0, 0.0),
        first_steps: Mapping[int, int] | None = None,
        slot: int | None = None,
    ):
        if not 0 <= receiver < n_users:
            raise ValueError(f"receiver must be in 0 … {n_users - 1}, got {receiver}")
        self.run_id, self.receiver, self.n_users = run_id, int(receiver), int(n_users)
        self.slot = slot
        self.rate_hz, self.n_steps = float(rate_hz), int(n_steps)
        self.start_ns = None if start_ns is None else int(start_ns)
        # Integer ns: deadline of step u = start_ns + u * period_ns, exact at epoch scale
        # (a float has a 256 ns grain at 1.7e18 ns). Same rounding as peer.clock's period.
        self.period_ns = period_ns(self.rate_hz)
        self.senders = [s for s in range(n_users) if s != receiver]
        given = initial if isinstance(initial, Mapping) else {s: initial for s in self.senders}
        self._links: dict[int, _Link] = {}
        for s in self.senders:
            first = int((first_steps or {}).get(s, 0))
            constant = constant_link(network_cfg, s, receiver, self.rate_hz)
            sched = None
            if constant is None:
                sched = sent_from(link_schedule(network_cfg, s, receiver, self.n_steps + 1, self.rate_hz), first)
            x0, v0 = given[s]
            self._links[s] = _Link(s, sched, constant, self.n_steps, first, float(x0), float(v0))
        self._order = [self._links[s] for s in self.senders]
        self._rejected: Counter[str] = Counter()
        # The subscriber side and the loop may be different threads. The per-message methods take
        # it with acquire()/release() in try/finally rather than `with`: 77 ns against 159 here,
        # paid once or twice for every state a peer receives.
        self._lock = threading.Lock()

    # ------------------------------------------------------------ subscriber thread

    def deliver(self, payload: bytes, arrival_ns: int) -> StateMessage | None:
        """Accept one payload from the transport, received at ``arrival_ns`` (the peer clock, as
        ``start_ns``). Returns the decoded message if it was a state of this run (None: rejected)."""
        try:
            msg = decode_state(payload, self.slot)
        except CodecError as exc:
            self._reject(exc.reason)
            return None
        except Exception:  # noqa: BLE001 — the subscriber thread must survive anything
            self._reject("undecodable")
            return None
        run_id, sender, m, x, v, send_ns = msg
        link = self._links.get(sender)  # None: out of range, or the receiver itself
        if run_id != self.run_id or link is None:
            self._reject(
                "foreign_run"
                if run_id != self.run_id
                else "own_sender"
                if sender == self.receiver
                else "sender_out_of_range"
            )
            return None
        lock = self._lock
        lock.acquire()
        try:
            if not self._admit(link, m):
                return None
            offset = link.offset
            if offset is not None:
                usable, drawn = m + offset, link.const_delay_ms
                if self.start_ns is None:  # lockstep: every delay is the drawn one, counted at the end
                    link.n_const_delays += 1
                    heapq.heappush(link.pending, (usable, m, x, v, 0))
                    return msg
            else:
                sched = link.sched
                assert sched is not None
                if link.special[m] and not self._special(link, m, payload):
                    return msg
                usable, drawn = int(sched.usable_step[m]), float(sched.delay_ms[m])
            if self.start_ns is None:
                link.delays.add(drawn)
            else:
                link.delays.add(max(drawn, (arrival_ns - send_ns) / 1e6))
                if int(arrival_ns) > self.start_ns + usable * self.period_ns:
                    link.late += 1
            heapq.heappush(link.pending, (usable, m, x, v, int(arrival_ns)))
        finally:
            lock.release()
        return msg

    def _reject(self, reason: str) -> None:
        with self._lock:
            self._rejected[reason] += 1

    def _admit(self, link: _Link, m: int) -> bool:
        """Under the lock: whether message m of ``link`` is new and in range (then it has arrived
        and counts as sent); a rejected one is counted by reason."""
        if m >= link.n_messages or m < link.first:
            link.rejected += 1
            self._rejected["step_out_of_range"] += 1
            return False
        if link.gone:
            link.after_gone += 1
            self._rejected["after_gone"] += 1
            return False
        if m == link.floor and not link.above:  # the next in order, as the transport brings them
            link.floor = m + 1
        elif link.arrived(m):
            link.rejected += 1
            self._rejected["repeated"] += 1
            return False
        else:
            link.mark_arrived(m)
        link.sent += 1
        return True

    def deliver_all(self, payload: bytes, arrival_ns: int) -> tuple[int, list[StateMessage]]:
        """:meth:`deliver` for a transport message that may be a batch of states
        (network.wire.codec.encode_batch), each part as if it had come alone, in order:
        (messages it carried: 1, or the batch's parts; the states of this run among them).
        A malformed batch is one message, rejected whole (``bad_batch``)."""
        if payload[:1] != BATCH_TAG:
            msg = self.deliver(payload, arrival_ns)
            return 1, [] if msg is None else [msg]
        try:
            parts = split_batch(payload, MAX_SIZE if self.slot is None else MAX_VECTOR_SIZE)
        except CodecError as exc:
            self._reject(exc.reason)
            return 1, []
        out = []
        for part in parts:
            msg = self.deliver(part, arrival_ns)
            if msg is not None:
                out.append(msg)
        return len(parts), out

    def _special(self, link: _Link, m: int, payload) -> bool:
        """Count what the shim did to message m beyond a plain delay; False if no copy is usable.

        Under the inbox lock. A corrupted copy is the payload with the scheduled bit flipped,
        decoded: the checksum must reject it (CRC-32 catches every single-bit error), and it
        is dropped whatever the decoder says, as the reference never uses it.
        """
        sched = link.sched
        if sched.lost[m]:
            link.n_lost += 1
            link.n_overlimit += int(sched.overlimit[m])
            return False
        link.n_reordered += int(sched.reordered[m])
        for u32 in sched.corrupt_bits[m].tolist():
            if u32 >= 0:
                try:
                    decode_state(flip_bit(bytes(payload), u32), self.slot)
                    link.n_undetected += 1
                except CodecError:
                    link.n_corrupted += 1
        if sched.duplicated[m]:
            link.n_duplicated += 1
        return int(sched.usable_step[m]) != NEVER

    # ------------------------------------------------------------ control loop

    def take(self, k: int) -> tuple[list[int], list[float], list[float]]:
        """Neighbour states for update k, ascending sender order: (steps, x, v).

        Per neighbour, the newest arrived message with usable_step <= k (kept from earlier
        updates if nothing newer), or (-1, x0, v0) if none yet.
        """
        steps: list[int] = []
        xs: list[float] = []
        vs: list[float] = []
        lock = self._lock
        lock.acquire()
        try:
            for link in self._order:
                heap = link.pending
                if heap and heap[0][0] <= k:
                    newest, fresh = link.newest, False
                    while heap and heap[0][0] <= k:
                        item = heapq.heappop(heap)
                        if item[1] > newest:
                            if fresh:
                                link.stale += 1  # superseded within this update, never used
                            newest, link.x, link.v, fresh = item[1], item[2], item[3], True
                        else:
                            link.stale += 1  # older than what is already in use
                    link.newest = newest
                steps.append(link.newest)
                xs.append(link.x)
                vs.append(link.v)
        finally:
            lock.release()
        return steps, xs, vs

    def _step_in_run(self, k: int) -> int:
        """k clamped to 0 … n_steps (the cheap test first: it is nearly always inside)."""
        return k if 0 <= k <= self.n_steps else min(max(int(k), 0), self.n_steps)

    def _missing(self, k: int) -> list[int]:
        kk = self._step_in_run(k)
        out = []
        for link in self._order:
            if link.missing_at(kk):
                out.append(link.src)
        return out

    def is_missing(self, sender: int, k: int) -> bool:
        """Lockstep: whether ``sender``'s newest non-lost message with usable_step <= k has not
        arrived (:meth:`missing` for one sender, O(1): a loop that blocks re-checks only the
        sender of what just came in, not all N − 1)."""
        kk = self._step_in_run(k)
        lock = self._lock
        lock.acquire()
        try:
            return self._links[sender].missing_at(kk)
        finally:
            lock.release()

    def missing(self, k: int) -> list[int]:
        """Lockstep: live senders whose newest non-lost message with usable_step <= k has not arrived.

        A dead sender is still waited for while it is live: the peer drops it (:meth:`set_live`)
        from the first step that needs a state of it that never came (:meth:`first_missing`)."""
        lock = self._lock
        lock.acquire()
        try:
            return self._missing(k)
        finally:
            lock.release()

    def set_live(self, senders) -> None:
        """The senders :meth:`take` and :meth:`missing` cover from now on (ascending; the loop thread)."""
        with self._lock:
            self._order = [self._links[s] for s in senders]

    def gone(self) -> list[int]:
        """The senders declared dead so far (:meth:`mark_gone`), ascending."""
        with self._lock:
            return [s for s in self.senders if self._links[s].gone]

    def first_missing(self, sender: int, k: int) -> int:
        """The first step >= k whose newest usable state of ``sender`` has not arrived (n_steps + 1 if none).

        For a dead sender this is the first step that needs a state it never sent to this
        receiver: a lockstep peer can run every step before it and none from it on."""
        with self._lock:
            link = self._links[sender]
            for step in range(max(int(k), 1), self.n_steps + 1):
                if link.missing_at(step):
                    return step
            return self.n_steps + 1

    def mark_gone(self, sender: int) -> bool:
        """The sender died (the orchestrator's ``ctl/gone``, or its liveliness token went):
        anything it still sends is dropped (``after_gone``), so what has arrived is all there
        will be; the peer then drops the sender from a step of its choosing (:meth:`set_live`,
        :meth:`first_missing`), so nobody is ever coupled to its frozen last state.
        Returns True if this changed anything."""
        with self._lock:
            link = self._links.get(int(sender)) if isinstance(sender, int) else None
            if link is None or link.gone:
                return False
            link.gone = True
            return True

    # ------------------------------------------------------------ statistics

    def link_stats(self) -> list[dict]:
        """One dict per incoming link src→receiver, ascending src (delays in ms; None if no data)."""
        out = []
        with self._lock:
            for link in (self._links[s] for s in self.senders):
                d = link.delays
                if link.n_const_delays:
                    d.add_many(link.const_delay_ms, link.n_const_delays)
                    link.n_const_delays = 0
                out.append(
                    {
                        "src": link.src,
                        "dst": self.receiver,
                        "sent": link.sent,
                        "delivered": link.sent - link.n_lost,
                        "lost": link.n_lost,
                        "duplicated": link.n_duplicated,
                        "corrupted": link.n_corrupted,
                        "corrupt_undetected": link.n_undetected,
                        "reordered": link.n_reordered,
                        "overlimit": link.n_overlimit,
                        "stale": link.stale,
                        "loss_rate": link.n_lost / link.sent if link.sent else 0.0,
                        "delay_ms_mean": d.mean(),
                        "delay_ms_std": d.std(),
                        "delay_ms_p99": d.percentile(99),
                        "late_by_transport": link.late,
                        "rejected": link.rejected,
                        "pending": len(link.pending),
                        "gone": link.gone,
                        "after_gone": link.after_gone,
                    }
                )
        return out

    def rejected(self) -> dict[str, int]:
        """Receiver-wide rejected payloads by reason (codec reasons, foreign_run, own_sender, …)."""
        with self._lock:
            return dict(self._rejected)
