"""The shim's per-packet decisions against the Linux kernel's, transcribed packet by packet.

``KernelNetem`` below is a straight transcription, written from the C and not from the shim, of
Linux 6.18 ``net/sched/sch_netem.c``: netem_enqueue (duplicate, loss_event, the clone made
before corruption and re-enqueued at the root *after* the limit check, corrupt, limit,
reorder/gap, tabledist, the rate's "last packet in queue is reference point",
tfifo_enqueue), netem_dequeue (the reordered queue first, netem_peek, the slot test,
get_slot_next), get_crandom, loss_gilb_ell, loss_4state, tabledist and packet_time_ns; with
the kernel's own state numbering (GOOD_STATE = 1, TX_IN_GAP_PERIOD = 1, …). ``tc_netem``
transcribes iproute2 ``tc/q_netem.c`` netem_parse_opt's conversions and defaults (get_percent,
gemodel r = 1 − p since 90f0b587, h = UINT32_MAX − (1−h), loss state p31 = 1 − p13,
p32 = 0, p23 = 1, p14 = 0, gap 1 with a reorder probability, get_rate64's bits/8) and
netem_change / get_slot's (jitter capped at INT_MAX, slot packets/bytes 0 = INT_MAX).

The kernel draws every u32 from one prandom state; the shim keeps one stream per purpose
(network/shim/schedule.py's table), so the harness feeds each of the kernel's
``prandom_u32_state`` call sites the shim's stream for that site, draw m for message m
(the k-th for the k-th slot). Given the same u32s, every packet's fate must be the same:
dropped or not, by the loss model or a full queue, corrupted (and the bit draw), reordered,
and its departure time to the ns — for the vectorised path and for the event simulation.
The time driver: message m enqueued at rint(m·1e9/rate_hz) ns, dequeue after every
enqueue, the watchdog at max(time_to_send, slot_next), a due watchdog before an enqueue.
"""

from __future__ import annotations

import heapq
import math
from collections import deque

import numpy as np
import pytest

from haptic_coop.network.shim import schedule as S
from haptic_coop.network.shim.netem import dist_table
from haptic_coop.network.shim.schedule import link_conditions, link_fates, wire_bytes

RATE_HZ = 1000.0
UINT32_MAX = 0xFFFFFFFF
INT_MAX = 0x7FFFFFFF
NSEC_PER_SEC = 1_000_000_000
NETEM_DIST_SCALE = 8192

# sch_netem.c's enums
CLG_RANDOM, CLG_4_STATES, CLG_GILB_ELL = 0, 1, 2
TX_IN_GAP_PERIOD, TX_IN_BURST_PERIOD, LOST_IN_GAP_PERIOD, LOST_IN_BURST_PERIOD = 1, 2, 3, 4
GOOD_STATE, BAD_STATE = 1, 2


# ---------------------------------------------------------------- tc/q_netem.c


def get_percent(percent: float) -> int:
    """q_netem.c set_percent(get_percent): rint(per * UINT32_MAX), per = parse_percent (x% → x/100)."""
    return int(np.rint(percent / 100.0 * UINT32_MAX))


def set_percent(per: float) -> int:
    return int(np.rint(per * UINT32_MAX))


def get_time64_ms(ms: float) -> int:
    return int(np.rint(ms * 1e6))


def tc_netem(c: dict) -> dict:
    """netem_parse_opt + netem_change/get_slot/get_rate for one interval's conditions (percent, ms units)."""
    q = {
        "latency": get_time64_ms(c["delay_ms"]),
        "jitter": min(abs(get_time64_ms(c["jitter_ms"])), INT_MAX),  # netem_change caps jitter
        "dist": None if c["jitter_distribution"] == "uniform" else dist_table(c["jitter_distribution"]).tolist(),
        "high_bits": c["jitter_correlation_mode"] == "high_bits",  # not netem's (the shim's option)
        "delay_corr": get_percent(c["jitter_correlation"]),
        "loss_model": CLG_RANDOM,
        "loss": get_percent(c["loss"]),
        "loss_corr": get_percent(c["loss_correlation"]),
        "duplicate": get_percent(c["duplicate"]),
        "dup_corr": get_percent(c["duplicate_correlation"]),
        "corrupt": get_percent(c["corrupt"]),
        "corrupt_corr": get_percent(c["corrupt_correlation"]),
        "limit": c["limit"],
        "gap": 0,
        "reorder": 0,
        "reorder_corr": 0,
        "rate": 0,
        "packet_overhead": 0,
        "cell_size": 0,
        "cell_overhead": 0,
        "slot": None,
    }
    if c["gemodel"] is not None:
        g = c["gemodel"]
        p = g["p"] / 100.0
        q["loss_model"], q["loss"] = CLG_GILB_ELL, 0
        q["a1"] = set_percent(p)
        q["a2"] = set_percent(1.0 - p) if g["r"] is None else get_percent(g["r"])  # "set defaults"
        q["a3"] = UINT32_MAX - get_percent(g["one_minus_h"])  # "netem option is 1-h but kernel expects h"
        q["a4"] = get_percent(g["one_minus_k"])
    if c["loss_state"] is not None:
        g = c["loss_state"]
        p13 = g["p13"] / 100.0
        q["loss_model"], q["loss"] = CLG_4_STATES, 0
        q["a1"] = set_percent(p13)  # p13
        q["a2"] = set_percent(1.0 - p13) if g["p31"] is None else get_percent(g["p31"])  # p31
        q["a3"] = get_percent(g["p32"])  # p32
        q["a4"] = get_percent(g["p14"])  # p14
        q["a5"] = get_percent(g["p23"])  # p23
    if c["reorder"] is not None and c["reorder"]["percent"] > 0:
        q["reorder"] = get_percent(c["reorder"]["percent"])
        q["reorder_corr"] = get_percent(c["reorder"]["correlation"])
        q["gap"] = c["reorder"]["gap"] or 1  # "if (opt.gap == 0) opt.gap = 1"
    if c["rate"] is not None:
        r = c["rate"]
        q["rate"] = int(r["bits_per_s"] / 8)  # get_rate64: "bps /= 8; /* -> bytes per second */"
        q["packet_overhead"], q["cell_size"], q["cell_overhead"] = (
            r["packet_overhead"],
            r["cell_size"],
            r["cell_overhead"],
        )
    s = c["slot"]
    if s is not None:
        cfg = {
            "min_delay": 0,
            "max_delay": 0,
            "dist_delay": 0,
            "dist_jitter": 0,
            "dist": None,
            "max_packets": s["packets"] or INT_MAX,  # get_slot
            "max_bytes": s["bytes"] or INT_MAX,
        }
        if s["distribution"] is not None:
            cfg["dist"] = dist_table(s["distribution"]).tolist()
            cfg["dist_delay"] = get_time64_ms(s["delay_ms"])
            cfg["dist_jitter"] = min(INT_MAX, abs(get_time64_ms(s["jitter_ms"])))
        else:
            cfg["min_delay"] = get_time64_ms(s["min_delay_ms"])
            cfg["max_delay"] = cfg["min_delay"] if s["max_delay_ms"] is None else get_time64_ms(s["max_delay_ms"])
        if cfg["min_delay"] | cfg["max_delay"] | cfg["dist_jitter"]:
            q["slot"] = cfg
    return q


# ---------------------------------------------------------------- net/sched/sch_netem.c


class Skb:
    __slots__ = ("m", "clone", "time_to_send", "len", "tc_depth")

    def __init__(self, m: int, clone: bool, length: int):
        self.m, self.clone, self.len, self.tc_depth, self.time_to_send = m, clone, length, int(clone), 0


class Prandom:
    """prandom_u32_state, per call site: the shim's stream for that site, draw m for message m."""

    ORIG = {"dup": S._DUPLICATE, "loss": S._LOSS, "ge1": S._GE_TRANSITION, "ge2": S._GE_LOSS}
    ORIG |= {"corrupt": S._CORRUPT, "reorder": S._REORDER, "delay": S._DELAY}
    CLONE = {"loss": S._DUP_LOSS, "ge1": S._DUP_GE_TRANSITION, "ge2": S._DUP_LOSS}
    CLONE |= {"corrupt": S._DUP_CORRUPT, "reorder": S._DUP_REORDER, "delay": S._DUP_DELAY}

    def __init__(self, seed: int, src: int, dst: int, n: int):
        self.key, self.n, self.cache = (seed, src, dst), n, {}
        self.slot_k = 0

    def _stream(self, purpose: int, n: int) -> list:
        if purpose not in self.cache or len(self.cache[purpose]) < n:
            self.cache[purpose] = S.draws(*self.key, purpose, n).tolist()
        return self.cache[purpose]

    def u32(self, site: str, skb: Skb) -> int:
        purpose = (self.CLONE if skb.clone else self.ORIG)[site]
        return self._stream(purpose, self.n)[skb.m]

    def slot(self) -> int:
        self.slot_k += 1
        return self._stream(S._SLOT, max(4 * self.n, self.slot_k))[self.slot_k - 1]

    def init_crandom(self, which: int) -> int:
        return self._stream(S._INIT, 5)[which]


class Crnd:
    def __init__(self, last: int):
        self.last, self.rho = last, 0


class KernelNetem:
    """struct netem_sched_data and its functions; ``q`` holds the tc-converted parameters."""

    def __init__(self, prng: Prandom):
        self.prng = prng
        self.delay_cor = Crnd(prng.init_crandom(S._INIT_DELAY))
        self.loss_cor = Crnd(prng.init_crandom(S._INIT_LOSS))
        self.dup_cor = Crnd(prng.init_crandom(S._INIT_DUP))
        self.reorder_cor = Crnd(prng.init_crandom(S._INIT_REORDER))
        self.corrupt_cor = Crnd(prng.init_crandom(S._INIT_CORRUPT))
        self.q: dict = {}
        self.counter = 0
        self.clg_state_ge = GOOD_STATE
        self.clg_state_gi = TX_IN_GAP_PERIOD
        self.tfifo: list = []  # rb-tree + linear list, ordered by time_to_send then arrival
        self.seq = 0
        self.sch_q: deque = deque()  # sch->q, the reordered packets
        self.slot_config = None
        self.slot_next = 0
        self.packets_left = self.bytes_left = 0
        self.slot_on = False
        self.watchdog = None
        self.log: dict = {}  # (m, clone) → [fate, time, corrupted, reordered]
        self.overlimit: set = set()

    def configure(self, q: dict, now: int) -> None:
        """New parameters at a schedule boundary: the state carries on (the shim's semantics), slots restart."""
        old_slot = self.q.get("slot", "unset")
        self.q = q
        for crnd, key in ((self.delay_cor, "delay_corr"), (self.loss_cor, "loss_corr"), (self.dup_cor, "dup_corr")):
            crnd.rho = q[key]
        self.reorder_cor.rho, self.corrupt_cor.rho = q["reorder_corr"], q["corrupt_corr"]
        if q["slot"] != old_slot:
            self.slot_config = q["slot"]
            self.slot_on = q["slot"] is not None
            if self.slot_on:
                self.packets_left = self.slot_config["max_packets"]
                self.bytes_left = self.slot_config["max_bytes"]
                self.slot_next = now

    # get_crandom - correlated random number generator
    def get_crandom(self, state: Crnd | None, site: str, skb: Skb) -> int:
        if state is None or state.rho == 0:
            return self.prng.u32(site, skb)
        value = self.prng.u32(site, skb)
        rho = state.rho + 1
        answer = (value * ((1 << 32) - rho) + state.last * rho) >> 32
        state.last = answer
        return answer

    def loss_4state(self, skb: Skb) -> bool:
        q, rnd = self.q, self.prng.u32("loss", skb)
        st = self.clg_state_gi
        if st == TX_IN_GAP_PERIOD:
            if rnd < q["a4"]:
                self.clg_state_gi = LOST_IN_GAP_PERIOD
                return True
            elif rnd < (q["a1"] + q["a4"]) & UINT32_MAX:
                self.clg_state_gi = LOST_IN_BURST_PERIOD
                return True
            else:
                self.clg_state_gi = TX_IN_GAP_PERIOD
        elif st == TX_IN_BURST_PERIOD:
            if rnd < q["a5"]:
                self.clg_state_gi = LOST_IN_BURST_PERIOD
                return True
            else:
                self.clg_state_gi = TX_IN_BURST_PERIOD
        elif st == LOST_IN_BURST_PERIOD:
            if rnd < q["a3"]:
                self.clg_state_gi = TX_IN_BURST_PERIOD
            elif rnd < (q["a2"] + q["a3"]) & UINT32_MAX:
                self.clg_state_gi = TX_IN_GAP_PERIOD
            else:
                self.clg_state_gi = LOST_IN_BURST_PERIOD
                return True
        elif st == LOST_IN_GAP_PERIOD:
            self.clg_state_gi = TX_IN_GAP_PERIOD
        return False

    def loss_gilb_ell(self, skb: Skb) -> bool:
        q = self.q
        if self.clg_state_ge == GOOD_STATE:
            if self.prng.u32("ge1", skb) < q["a1"]:
                self.clg_state_ge = BAD_STATE
            if self.prng.u32("ge2", skb) < q["a4"]:
                return True
        elif self.clg_state_ge == BAD_STATE:
            if self.prng.u32("ge1", skb) < q["a2"]:
                self.clg_state_ge = GOOD_STATE
            if self.prng.u32("ge2", skb) > q["a3"]:
                return True
        return False

    def loss_event(self, skb: Skb) -> bool:
        q = self.q
        if q["loss_model"] == CLG_RANDOM:
            return bool(q["loss"]) and q["loss"] >= self.get_crandom(self.loss_cor, "loss", skb)
        if q["loss_model"] == CLG_4_STATES:
            return self.loss_4state(skb)
        return self.loss_gilb_ell(skb)

    def tabledist(self, mu: int, sigma: int, state: Crnd | None, site: str, skb: Skb | None, dist) -> int:
        if sigma == 0:
            return mu
        rnd = self.get_crandom(state, site, skb) if skb is not None else self.prng.slot()
        high = self.q["high_bits"] and site == "delay"  # the shim's non-netem option
        if dist is None:
            return (((rnd * 2 * sigma) >> 32 if high else rnd % (2 * sigma)) + mu) - sigma
        t = dist[(rnd * len(dist)) >> 32 if high else rnd % len(dist)]
        x = (sigma % NETEM_DIST_SCALE) * t
        if x >= 0:
            x += NETEM_DIST_SCALE // 2
        else:
            x -= NETEM_DIST_SCALE // 2
        return int(math.copysign(abs(x) // NETEM_DIST_SCALE, x)) + (sigma // NETEM_DIST_SCALE) * t + mu

    def packet_time_ns(self, length: int) -> int:
        q = self.q
        length += q["packet_overhead"]
        if q["cell_size"]:
            cells = length // q["cell_size"]
            if length > cells * q["cell_size"]:  # extra cell needed for remainder
                cells += 1
            length = cells * (q["cell_size"] + q["cell_overhead"])
        return (length * NSEC_PER_SEC) // q["rate"]

    def qlen(self) -> int:
        return len(self.tfifo) + len(self.sch_q)

    def tfifo_enqueue(self, skb: Skb) -> None:
        self.seq += 1
        heapq.heappush(self.tfifo, (skb.time_to_send, self.seq, skb))

    def netem_enqueue(self, skb: Skb, now: int) -> None:
        q = self.q
        count = 1
        # Random duplication
        if q["duplicate"] and skb.tc_depth == 0 and q["duplicate"] >= self.get_crandom(self.dup_cor, "dup", skb):
            count += 1
        # Drop packet?
        if self.loss_event(skb):
            count -= 1
        if count == 0:
            self.log[(skb.m, skb.clone)] = ["lost"]
            return
        skb2 = Skb(skb.m, True, skb.len) if count > 1 else None
        corrupted = bool(q["corrupt"]) and q["corrupt"] >= self.get_crandom(self.corrupt_cor, "corrupt", skb)
        if self.qlen() >= q["limit"]:
            self.overlimit.add(skb.m)
            self.log[(skb.m, skb.clone)] = ["overlimit"]
            return
        if skb2 is not None:
            self.netem_enqueue(skb2, now)  # rootq->enqueue(skb2, ...)
        if (
            q["gap"] == 0
            or self.counter < q["gap"] - 1
            or q["reorder"] < self.get_crandom(self.reorder_cor, "reorder", skb)
        ):
            delay = self.tabledist(q["latency"], q["jitter"], self.delay_cor, "delay", skb, q["dist"])
            t_now = now
            if q["rate"]:
                last = self.sch_q[-1].time_to_send if self.sch_q else None
                if self.tfifo:
                    t_last = max(t for t, _, _ in self.tfifo)
                    if last is None or t_last > last:
                        last = t_last
                if last is not None:
                    delay -= last - t_now
                    delay = max(0, delay)
                    t_now = last
                delay += self.packet_time_ns(skb.len)
            skb.time_to_send = t_now + delay
            self.counter += 1
            self.tfifo_enqueue(skb)
            self.log[(skb.m, skb.clone)] = ["queued", None, corrupted, False]
        else:
            skb.time_to_send = now
            self.counter = 0
            self.sch_q.appendleft(skb)  # __qdisc_enqueue_head
            self.log[(skb.m, skb.clone)] = ["queued", None, corrupted, True]

    def get_slot_next(self, now: int) -> None:
        c = self.slot_config
        if c["dist"] is None:
            next_delay = c["min_delay"] + (((c["max_delay"] - c["min_delay"]) * self.prng.slot()) >> 32)
        else:
            next_delay = self.tabledist(c["dist_delay"], c["dist_jitter"], None, "slot", None, c["dist"])
        self.slot_next = now + next_delay
        self.packets_left = c["max_packets"]
        self.bytes_left = c["max_bytes"]

    def deliver(self, skb: Skb, now: int) -> None:
        self.log[(skb.m, skb.clone)][1] = now

    def netem_dequeue(self, now: int) -> None:
        while True:
            if self.sch_q:
                self.deliver(self.sch_q.popleft(), now)
                continue
            if not self.tfifo:
                self.watchdog = None
                return
            time_to_send, _, skb = self.tfifo[0]
            if self.slot_on and self.slot_next < time_to_send:
                get = self.get_slot_next
                get(now)
            if time_to_send <= now and (not self.slot_on or self.slot_next <= now):
                heapq.heappop(self.tfifo)
                if self.slot_on:
                    self.packets_left -= 1
                    self.bytes_left -= skb.len
                    if self.packets_left <= 0 or self.bytes_left <= 0:
                        self.get_slot_next(now)
                self.deliver(skb, now)
                continue
            self.watchdog = max(time_to_send, self.slot_next) if self.slot_on else time_to_send
            return


def kernel_run(network: dict, src: int, dst: int, n: int, rate_hz: float = RATE_HZ) -> KernelNetem:
    """Messages 0 … n-1 through KernelNetem: parameters per interval, watchdog, enqueue, dequeue."""
    k = KernelNetem(Prandom(int(network.get("seed", 0)), src, dst, n))
    segments = link_conditions(network, src, dst)
    sizes = wire_bytes(src, np.arange(n)).tolist()
    boundary = [(math.ceil(a * rate_hz - 1e-9), int(round(a * NSEC_PER_SEC)), tc_netem(c)) for a, _, c in segments]
    pending = deque(boundary)
    for m in range(n):
        now = int(np.rint(m * (NSEC_PER_SEC / rate_hz)))
        while True:  # what is due before this enqueue, in time order (a change before a watchdog at a tie)
            t_change = pending[0][1] if pending and pending[0][0] <= m else None
            t_wd = k.watchdog if k.watchdog is not None and k.watchdog <= now else None
            if t_change is None and t_wd is None:
                break
            if t_change is not None and (t_wd is None or t_change <= t_wd):
                k.configure(pending.popleft()[2], t_change)
            else:
                k.netem_dequeue(t_wd)
        k.netem_enqueue(Skb(m, False, sizes[m]), now)
        k.netem_dequeue(now)
    while k.watchdog is not None:
        k.netem_dequeue(k.watchdog)
    return k


def assert_same(network: dict, n: int = 3000, src: int = 0, dst: int = 1) -> tuple:
    """The shim's fates (vectorised where it applies, and the event simulation) equal the kernel's."""
    kern = kernel_run(network, src, dst, n)
    now = np.rint(np.arange(n) * (NSEC_PER_SEC / RATE_HZ)).astype(np.int64)
    for exact in (False, True):
        _, f = link_fates(network, src, dst, n, RATE_HZ, exact=exact)
        for m in range(n):
            for clone, out, dep, bit, reo in (
                (False, f.o_out, f.o_dep, f.o_bit, f.o_reordered),
                (True, f.c_out, f.c_dep, f.c_bit, f.c_reordered),
            ):
                k = kern.log.get((m, clone))
                where = (exact, m, clone, k)
                if k is None or k[0] != "queued":
                    assert not out[m], where
                    continue
                assert out[m], where
                assert dep[m] == k[1], (where, int(dep[m]) - int(now[m]))
                assert (bit[m] >= 0) == k[2], where
                assert reo[m] == k[3], where
        assert set(np.flatnonzero(f.overlimit).tolist()) == kern.overlimit, exact
    return kern, f


def fates_count(kern: KernelNetem) -> dict:
    out = {"lost": 0, "overlimit": 0, "queued": 0, "clones": 0, "corrupted": 0, "reordered": 0}
    for (_, clone), k in kern.log.items():
        out[k[0]] += 1
        out["clones"] += clone
        if k[0] == "queued":
            out["corrupted"] += k[2]
            out["reordered"] += k[3]
    return out


def net(**kw) -> dict:
    base = {"delay_ms": 10.0, "seed": 7}
    base.update(kw)
    return base


def rate(bits: float, **kw) -> dict:
    return {"bits_per_s": bits, "packet_overhead": 0, "cell_size": 0, "cell_overhead": 0, **kw}


CASES = {
    "uniform jitter": net(jitter_ms=3.0),
    "uniform jitter 50% (the kernel's low bits)": net(delay_ms=100.0, jitter_ms=10.0, jitter_correlation=50.0),
    "normal jitter 30%": net(jitter_ms=4.0, jitter_distribution="normal", jitter_correlation=30.0),
    "pareto jitter, negative delays": net(delay_ms=1.0, jitter_ms=6.0, jitter_distribution="pareto"),
    "paretonormal, high bits (not netem's)": net(
        jitter_ms=4.0, jitter_distribution="paretonormal", jitter_correlation=70.0, jitter_correlation_mode="high_bits"
    ),
    "loss random 10% 25%": net(loss=10.0, loss_correlation=25.0),
    "loss 3%, duplicate 20% 40%": net(jitter_ms=2.0, loss=3.0, duplicate=20.0, duplicate_correlation=40.0),
    "loss 30% 50%, duplicate 30%, delay corr": net(
        jitter_ms=2.0, jitter_correlation=40.0, loss=30.0, loss_correlation=50.0, duplicate=30.0
    ),
    "loss 100%, duplicate 10%": net(loss=100.0, duplicate=10.0),
    "gemodel p (tc's defaults)": net(gemodel={"p": 10.0, "r": None, "one_minus_h": 100.0, "one_minus_k": 0.0}),
    "gemodel full, duplicate 15%": net(
        gemodel={"p": 4.0, "r": 30.0, "one_minus_h": 70.0, "one_minus_k": 2.0}, duplicate=15.0, jitter_ms=1.0
    ),
    "loss state, duplicate 20%": net(
        loss_state={"p13": 3.0, "p31": 40.0, "p32": 20.0, "p23": 30.0, "p14": 2.0}, duplicate=20.0
    ),
    "loss state defaults": net(loss_state={"p13": 8.0, "p31": None, "p32": 0.0, "p23": 100.0, "p14": 0.0}),
    "reorder 25% gap 5": net(jitter_ms=2.0, reorder={"percent": 25.0, "correlation": 0.0, "gap": 5}),
    "reorder 30% 50%, duplicate 10%": net(reorder={"percent": 30.0, "correlation": 50.0, "gap": 1}, duplicate=10.0),
    "corrupt 5%, duplicate 20%": net(corrupt=5.0, duplicate=20.0),
    "corrupt 25% 30%, loss 5%": net(corrupt=25.0, corrupt_correlation=30.0, loss=5.0, duplicate=10.0),
    "rate 2 Mbit/s, jitter": net(jitter_ms=1.0, rate=rate(2e6)),
    "rate with cells, duplicate": net(
        rate=rate(3e6, packet_overhead=24, cell_size=48, cell_overhead=5), duplicate=20.0
    ),
    "rate 1 Mbit/s, overloaded to the limit": net(delay_ms=5.0, rate=rate(1e6), limit=50),
    "rate, negative delays, reorder": net(
        delay_ms=1.0,
        jitter_ms=3.0,
        jitter_distribution="normal",
        rate=rate(2e6),
        reorder={"percent": 20.0, "correlation": 0.0, "gap": 2},
        duplicate=20.0,
    ),
    "limit 5": net(limit=5, duplicate=30.0, jitter_ms=4.0),
    "slot 2-5 ms": net(delay_ms=3.0, slot={**S.SLOT_DEFAULTS, "min_delay_ms": 2.0, "max_delay_ms": 5.0}),
    "slot packets 3 bytes 500, rate": net(
        delay_ms=2.0,
        jitter_ms=1.0,
        slot={**S.SLOT_DEFAULTS, "min_delay_ms": 1.0, "max_delay_ms": 4.0, "packets": 3, "bytes": 500},
        rate=rate(4e6),
        duplicate=10.0,
    ),
    "slot distribution normal": net(
        slot={**S.SLOT_DEFAULTS, "distribution": "normal", "delay_ms": 3.0, "jitter_ms": 2.0, "packets": 2}
    ),
    "everything": net(
        jitter_ms=3.0,
        jitter_distribution="normal",
        jitter_correlation=20.0,
        gemodel={"p": 5.0, "r": 40.0, "one_minus_h": 80.0, "one_minus_k": 1.0},
        duplicate=15.0,
        duplicate_correlation=10.0,
        corrupt=4.0,
        corrupt_correlation=10.0,
        reorder={"percent": 10.0, "correlation": 30.0, "gap": 3},
        rate=rate(2.5e6, packet_overhead=20),
        limit=12,
    ),
    "schedule: models, rate and slots switch": net(
        jitter_ms=2.0,
        loss=5.0,
        schedule=[
            {"start_s": 0.5, "end_s": 1.0, "gemodel": {"p": 20.0}, "duplicate": 30.0, "rate": rate(2e6)},
            {"start_s": 1.0, "end_s": 1.5, "loss_state": {"p13": 10.0}, "slot": {"min_delay_ms": 1.0}},
            {"start_s": 1.5, "end_s": 2.5, "reorder": {"percent": 40.0, "gap": 2}, "corrupt": 10.0},
            {"start_s": 2.0, "end_s": 2.3, "slot": {"min_delay_ms": 0.5, "max_delay_ms": 3.0, "packets": 2}},
        ],
    ),
}


def _resolved(network: dict) -> dict:
    from haptic_coop.orchestrator.config import resolved, validate

    return resolved(validate({"users": {"count": 2}, "network": network}))["network"]


@pytest.mark.parametrize("name", sorted(CASES))
def test_shim_decides_as_the_kernel(name):
    """Every packet: the shim's fate == KernelNetem's on the same u32 draws (vectorised and simulated)."""
    network = _resolved(CASES[name])
    kern, _ = assert_same(network)
    counts = fates_count(kern)
    # A comparison that cannot fail is no test: each case exercises what it names.
    if "loss" in name or "gemodel" in name:
        assert counts["lost"] > 0, counts
    if "duplicate" in name and "loss 100%" not in name:
        assert counts["clones"] > 0, counts
    if "corrupt" in name:
        assert counts["corrupted"] > 0, counts
    if "reorder" in name:
        assert counts["reordered"] > 0, counts
    if "limit" in name:
        assert counts["overlimit"] > 0, counts


def test_loss_100_duplicate_10_passes_ten_percent():
    """count = 1 + dup − lost: a duplicated packet the loss draw drops still goes, once."""
    network = _resolved(net(loss=100.0, duplicate=10.0))
    s = S.link_schedule(network, 0, 1, 100_000, RATE_HZ)
    assert (~s.lost).mean() == pytest.approx(0.10, abs=0.004)
    assert not s.duplicated.any()


def test_the_clone_goes_first_and_correlations_skip_dropped_packets():
    """The clone's draws sit between its original's loss draw and the original's delay draw; a
    dropped packet advances no delay correlation. Checked against KernelNetem, and the
    alternative orders (clone after the original) would not match: tested on purpose."""
    network = _resolved(net(jitter_ms=5.0, jitter_correlation=80.0, loss=20.0, duplicate=30.0))
    kern, f = assert_same(network)
    clones = [m for (m, c), k in kern.log.items() if c and k[0] == "queued"]
    assert len(clones) > 100
    # With an 80 % delay correlation the clone's delay is not its original's: different draws.
    assert np.mean(f.c_dep[clones] != f.o_dep[clones]) > 0.9


def test_slot_releases_in_bursts_as_worked_by_hand():
    """delay 0, slot 2 ms (min = max), 1 kHz, worked through netem_dequeue by hand. get_slot opens
    a slot at t = 0, so message 0 leaves at once. Message 1 is due (1 ms) after slot_next (0):
    get_slot_next(1 ms) draws the next slot, at 3 ms; message 2 waits too; at 3 ms the watchdog
    releases 1 and 2, and 3, enqueued at 3 ms, finds slot_next = 3 ms and leaves. Message 4
    is due after slot_next again: next slot at 6 ms. So: a burst of three every 3 ms."""
    network = _resolved(net(delay_ms=0.0, slot={"min_delay_ms": 2.0}))
    _, f = link_fates(network, 0, 1, 12, RATE_HZ)
    assert (f.o_dep // 1_000_000).tolist() == [0, 3, 3, 3, 6, 6, 6, 9, 9, 9, 12, 12]
    assert_same(network, n=12)


VECTORISED = {
    "uniform jitter",
    "uniform jitter 50% (the kernel's low bits)",
    "normal jitter 30%",
    "pareto jitter, negative delays",
    "paretonormal, high bits (not netem's)",
    "loss random 10% 25%",
    "loss 3%, duplicate 20% 40%",
    "loss 30% 50%, duplicate 30%, delay corr",
    "loss 100%, duplicate 10%",
    "gemodel p (tc's defaults)",
    "gemodel full, duplicate 15%",
    "loss state, duplicate 20%",
    "loss state defaults",
    "reorder 25% gap 5",
    "reorder 30% 50%, duplicate 10%",
    "corrupt 5%, duplicate 20%",
    "corrupt 25% 30%, loss 5%",
    "rate 2 Mbit/s, jitter",
    "rate with cells, duplicate",
}


def test_vectorised_where_it_can():
    """Only slots, a queue that reaches its limit, and rate with negative delays need the (slower) simulation."""
    for name, network in CASES.items():
        k = S._link(_resolved(network), 0, 1, 3000, RATE_HZ)
        assert (S._vector_fates(k) is not None) == (name in VECTORISED), name
