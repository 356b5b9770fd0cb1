"""One link's netem qdisc, packet by packet and event by event: the case the vectorised path cannot do.

:func:`simulate` runs ``netem_enqueue`` for every message at its send time and
``netem_dequeue`` after every enqueue and whenever the qdisc watchdog fires, with the
same per-purpose draws as :mod:`network.shim.schedule` (its docstring has the mapping).
It is what a link needs when the queue's history decides a packet's fate:

* ``limit``: a full queue (``sch->q.qlen >= sch->limit``) drops the original and the
  clone it would have made, so the clone's draws never happen and every later chain
  and correlation step shifts;
* ``slot``: a packet leaves only when ``slot_next`` has come (get_slot_next draws the
  next slot start whenever the head of the queue is due after the current one, and
  after ``packets``/``bytes`` of a slot are used up);
* ``rate`` where the vectorised recursion does not hold (negative delays, rate on only
  some of the messages, slots holding packets past their time_to_send).

Dequeue is ideal: the device takes a packet the instant netem releases it, the watchdog
fires exactly at max(time_to_send, slot_next), and at a tie it fires before an enqueue.
Slots follow the schedule's intervals: where the slot configuration changes, slot_next
restarts at that instant with full packet and byte budgets (get_slot).
"""

from __future__ import annotations

import heapq
from collections import deque

import numpy as np

from haptic_coop.network.shim.loss import BAD, GE_START, GI_START, GOOD, LOST_BURST, LOST_GAP, TX_BURST, TX_GAP
from haptic_coop.network.shim.netem import crandom1, packet_time_ns, tabledist1
from haptic_coop.network.shim.schedule import (
    _CORRUPT,
    _CORRUPT_BIT,
    _DELAY,
    _DUP_CORRUPT,
    _DUP_CORRUPT_BIT,
    _DUP_DELAY,
    _DUP_GE_TRANSITION,
    _DUP_LOSS,
    _DUP_REORDER,
    _DUPLICATE,
    _GE_LOSS,
    _GE_TRANSITION,
    _INIT_CORRUPT,
    _INIT_DELAY,
    _INIT_DUP,
    _INIT_LOSS,
    _INIT_REORDER,
    _LOSS,
    _REORDER,
    _SLOT,
    GEMODEL,
    LOSS_STATE,
    RANDOM,
    Fates,
    Link,
    SlotConfig,
)

_U32 = 0xFFFFFFFF
_INF = float("inf")


def _ge1(state: int, u1: int, u2: int, p: int, r: int, h: int, k1: int) -> tuple[int, bool]:
    """loss_gilb_ell for one packet: (next state, lost)."""
    if state == GOOD:
        return (BAD if u1 < p else GOOD), u2 < k1
    return (GOOD if u1 < r else BAD), u2 > h


def _gi1(state: int, u: int, a1: int, a2: int, a3: int, a4: int, a5: int) -> tuple[int, bool]:
    """loss_4state for one packet: (next state, lost)."""
    if state == TX_GAP:
        if u < a4:
            return LOST_GAP, True
        if u < (a1 + a4) & _U32:
            return LOST_BURST, True
        return TX_GAP, False
    if state == TX_BURST:
        return (LOST_BURST, True) if u < a5 else (TX_BURST, False)
    if state == LOST_BURST:
        if u < a3:
            return TX_BURST, False
        if u < (a2 + a3) & _U32:
            return TX_GAP, False
        return LOST_BURST, True
    return TX_GAP, False  # LOST_IN_GAP_PERIOD


def simulate(k: Link) -> Fates:
    """Every copy's fate on link ``k``, by running the qdisc (see the module docstring)."""
    return _Qdisc(k).run()


class _Qdisc:
    """struct netem_sched_data for one link, on plain ints. Copy 2m is message m's original, 2m+1 its clone."""

    def __init__(self, k: Link):
        self.k, n = k, k.n
        self.n = n
        a = {name: v.tolist() for name, v in k.a.items()}
        self.a = a
        self.now, self.size = k.now.tolist(), k.size.tolist()
        rate = k.a["rate"]
        pt = packet_time_ns(k.size, rate, k.a["packet_overhead"], k.a["cell_size"], k.a["cell_overhead"])
        self.pt_l: list[int] = pt.tolist() if rate.any() else [0] * n
        zeros = [0] * n
        dup = any(a["dup_thr"])

        def pair(orig: int, clone: int, used: bool) -> tuple[list[int], list[int]]:
            """(original's, clone's) draws of one kernel call, or zeros where the call never happens."""
            if not used:
                return zeros, zeros
            return k.draws(orig).tolist(), (k.draws(clone).tolist() if dup else zeros)

        kinds = set(a["kind"])
        self.u_dup = k.draws(_DUPLICATE).tolist() if dup else zeros
        self.u_loss = pair(_LOSS, _DUP_LOSS, any(a["loss_thr"]) or LOSS_STATE in kinds)
        self.u_ge1 = pair(_GE_TRANSITION, _DUP_GE_TRANSITION, GEMODEL in kinds)
        self.u_ge2 = pair(_GE_LOSS, _DUP_LOSS, GEMODEL in kinds)
        self.u_cor = pair(_CORRUPT, _DUP_CORRUPT, any(a["corrupt_thr"]))
        self.u_reo = pair(_REORDER, _DUP_REORDER, any(a["gap"]))
        self.u_del = pair(_DELAY, _DUP_DELAY, any(a["sigma"]))
        # correlation states (init_crandom), loss chains, the reorder counter
        self.dup_last, self.loss_last = k.init(_INIT_DUP), k.init(_INIT_LOSS)
        self.cor_last, self.reo_last, self.del_last = k.init(_INIT_CORRUPT), k.init(_INIT_REORDER), k.init(_INIT_DELAY)
        self.ge, self.gi, self.counter = GE_START, GI_START, 0
        # the queues: tfifo (heap of (time_to_send, seq, copy)) and sch->q (reordered: (time_to_send, copy))
        self.tfifo: list[tuple[int, int, int]] = []
        self.headq: deque[tuple[int, int]] = deque()
        self.tmax: int | None = None  # the largest time_to_send in the tfifo
        self.watchdog: int | None = None
        self.seq = 0
        # slots
        self.slot: SlotConfig | None = None
        self.slot_next = self.packets_left = self.bytes_left = 0
        self.slot_k, self.slot_change = 0, 0
        self.slot_draws: list[int] = []
        # per copy
        self.out = [False] * (2 * n)
        self.dep = [0] * (2 * n)
        self.cor = [False] * (2 * n)
        self.reo = [False] * (2 * n)
        self.overlimit = [False] * n

    # ------------------------------------------------------------ slots

    def _slot_draw(self) -> int:
        i = self.slot_k
        if i >= len(self.slot_draws):
            self.slot_draws = self.k.draws(_SLOT, max(4 * self.n, 2 * (i + 1))).tolist()
        self.slot_k = i + 1
        return self.slot_draws[i]

    def get_slot_next(self, t: int) -> None:
        c = self.slot
        assert c is not None
        if c.dist is None:
            nxt = c.min_delay + (((c.max_delay - c.min_delay) * self._slot_draw()) >> 32)  # mul_u64_u32_shr(…, 32)
        else:
            nxt = tabledist1(c.dist_delay, c.dist_jitter, self._slot_draw(), c.dist)  # tabledist(…, NULL state, …)
        self.slot_next, self.packets_left, self.bytes_left = t + nxt, c.max_packets, c.max_bytes

    def _apply_slot(self, t: int, cfg: SlotConfig | None) -> None:
        self.slot = cfg
        if cfg is not None:  # get_slot: slot_next = now, full budgets
            self.slot_next, self.packets_left, self.bytes_left = t, cfg.max_packets, cfg.max_bytes

    # ------------------------------------------------------------ dequeue

    def dequeue(self, t: int) -> None:
        """netem_dequeue, called until it returns NULL; leaves the watchdog set (or None: empty)."""
        tfifo, headq, dep = self.tfifo, self.headq, self.dep
        while True:
            if headq:
                dep[headq.popleft()[1]] = t
                continue
            if not tfifo:
                self.watchdog = None
                return
            tts, _, cid = tfifo[0]
            slot = self.slot is not None
            if slot and self.slot_next < tts:
                self.get_slot_next(t)
            if tts <= t and (not slot or self.slot_next <= t):
                heapq.heappop(tfifo)
                if not tfifo:
                    self.tmax = None
                dep[cid] = t
                if slot:
                    self.packets_left -= 1
                    self.bytes_left -= self.size[cid // 2]
                    if self.packets_left <= 0 or self.bytes_left <= 0:
                        self.get_slot_next(t)
                continue
            self.watchdog = max(tts, self.slot_next) if slot else tts
            return

    def advance(self, t: float) -> None:
        """Fire every slot change and watchdog due at or before t, in time order (a change first at a tie)."""
        changes = self.k.slots
        while True:
            tc = changes[self.slot_change][0] if self.slot_change < len(changes) else None
            tw = self.watchdog
            if tc is not None and tc <= t and (tw is None or tc <= tw):
                self._apply_slot(tc, changes[self.slot_change][1])
                self.slot_change += 1
            elif tw is not None and tw <= t:
                self.dequeue(tw)
            else:
                return

    # ------------------------------------------------------------ enqueue

    def loss_event(self, m: int, clone: int) -> bool:
        a = self.a
        kind = a["kind"][m]
        if kind == RANDOM:
            thr = a["loss_thr"][m]
            if not thr:
                return False
            c, self.loss_last = crandom1(self.u_loss[clone][m], a["loss_rho"][m], self.loss_last)
            return thr >= c
        if kind == GEMODEL:
            u1, u2 = self.u_ge1[clone][m], self.u_ge2[clone][m]
            self.ge, lost = _ge1(self.ge, u1, u2, a["ge_p"][m], a["ge_r"][m], a["ge_h"][m], a["ge_k1"][m])
            return lost
        u = self.u_loss[clone][m]
        self.gi, lost = _gi1(self.gi, u, a["gi_a1"][m], a["gi_a2"][m], a["gi_a3"][m], a["gi_a4"][m], a["gi_a5"][m])
        return lost

    def corrupt_event(self, m: int, clone: int) -> bool:
        thr = self.a["corrupt_thr"][m]
        if not thr:
            return False
        c, self.cor_last = crandom1(self.u_cor[clone][m], self.a["corrupt_rho"][m], self.cor_last)
        return thr >= c

    def to_queue(self, m: int, clone: int, t: int) -> None:
        """The end of netem_enqueue: reorder (to the head, sent at once) or delay (tabledist, rate, tfifo)."""
        a, cid = self.a, 2 * m + clone
        self.out[cid] = True
        gap = a["gap"][m]
        if gap == 0 or self.counter < gap - 1:
            delayed = True
        else:
            c, self.reo_last = crandom1(self.u_reo[clone][m], a["reorder_rho"][m], self.reo_last)
            delayed = a["reorder_thr"][m] < c
        if not delayed:
            self.counter = 0
            self.reo[cid] = True
            self.headq.append((t, cid))  # __qdisc_enqueue_head: out at the next dequeue
            return
        sigma = a["sigma"][m]
        delay = a["mu"][m]
        if sigma:
            c, self.del_last = crandom1(self.u_del[clone][m], a["delay_rho"][m], self.del_last)
            delay = tabledist1(delay, sigma, c, a["dist"][m], bool(a["high_bits"][m]))
        start = t
        if a["rate"][m]:
            last = self.headq[-1][0] if self.headq else None
            if self.tmax is not None and (last is None or self.tmax > last):
                last = self.tmax
            if last is not None:
                # "Last packet in queue is reference point (now)": the time bonus is subtracted
                delay = max(0, delay - (last - t))
                start = last
            delay += self.pt_l[m]
        tts = start + delay
        self.counter += 1
        self.tmax = tts if self.tmax is None else max(self.tmax, tts)
        self.seq += 1
        heapq.heappush(self.tfifo, (tts, self.seq, cid))

    def enqueue(self, m: int, t: int) -> None:
        """netem_enqueue of message m's original (and of the clone it makes)."""
        a = self.a
        dup = False
        if a["dup_thr"][m]:
            c, self.dup_last = crandom1(self.u_dup[m], a["dup_rho"][m], self.dup_last)
            dup = a["dup_thr"][m] >= c
        lost = self.loss_event(m, 0)
        if lost and not dup:
            return  # count == 0
        self.cor[2 * m] = self.corrupt_event(m, 0)
        if len(self.tfifo) + len(self.headq) >= a["limit"][m]:
            self.overlimit[m] = True  # qdisc_drop_all, and the clone is freed unqueued
            return
        if dup and not lost and not self.loss_event(m, 1):
            self.cor[2 * m + 1] = self.corrupt_event(m, 1)
            self.to_queue(m, 1, t)  # rootq->enqueue(skb2) before the original is queued
        self.to_queue(m, 0, t)

    # ------------------------------------------------------------ the link's run

    def run(self) -> Fates:
        for m, t in enumerate(self.now):
            self.advance(t)
            self.enqueue(m, t)
            self.dequeue(t)  # __dev_xmit_skb runs the qdisc after every enqueue, a dropped packet's too
        self.advance(_INF)
        k, n = self.k, self.n
        outs, deps, cors, reos = (np.asarray(x) for x in (self.out, self.dep, self.cor, self.reo))
        o_cor, c_cor = outs[0::2] & cors[0::2], outs[1::2] & cors[1::2]
        none = np.full(n, -1, dtype=np.int64)
        return Fates(
            outs[0::2],
            outs[1::2],
            deps[0::2].astype(np.int64),
            deps[1::2].astype(np.int64),
            np.where(o_cor, k.draws(_CORRUPT_BIT), -1) if o_cor.any() else none,
            np.where(c_cor, k.draws(_DUP_CORRUPT_BIT), -1) if c_cor.any() else none,
            reos[0::2],
            reos[1::2],
            np.asarray(self.overlimit, dtype=bool),
        )
