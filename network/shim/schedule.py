"""The netem-like shim: per directed link, the fate of every message as a pure function.

Message m on link src→dst carries the sender's state of step m and is sent at m·T. Its
fate — which copies reach the receiver, when, and whether corrupted — is a pure function
of (network.seed, src, dst, m, the link's conditions), so the reference simulator computes
exactly what a receiver's :class:`network.shim.inbox.Inbox` does, without any messages,
and one seed gives one network. The decisions are those of Linux ``sch_netem.c``: given
the same u32 draws, the same packets are lost, duplicated, corrupted, reordered, and
delayed by the same number of ns (tests/test_netem_kernel.py transcribes the kernel).

Randomness. The kernel draws every u32 from one prandom state, per packet, in a fixed
order; the shim keeps one counter-based stream per *purpose* instead (numpy Philox keyed
by SeedSequence([seed, src, dst, purpose])), so that a message's draws never depend on
how many messages are computed nor on other purposes. (Its fate does not either, except
with slots: messages queued together share slots, so a later one can change when an
earlier one leaves; schedule a link over the whole run, as the peers and the reference do.)
Message m takes draw m of each of its purposes; its clone (netem's duplicate) takes draw
m of the clone's purposes:

    kernel call (netem_enqueue order)        original m       its clone
    duplicate: get_crandom(dup_cor)          _DUPLICATE       (never: a clone is not duplicated)
    loss random: get_crandom(loss_cor)       _LOSS            _DUP_LOSS
    loss gemodel: transition, loss draw      _GE_TRANSITION,  _DUP_GE_TRANSITION,
                                             _GE_LOSS         _DUP_LOSS
    loss state: one draw                     _LOSS            _DUP_LOSS
    corrupt: get_crandom(corrupt_cor)        _CORRUPT         _DUP_CORRUPT
    (the bit to flip; the kernel's           _CORRUPT_BIT     _DUP_CORRUPT_BIT
     get_random_u32_below)
    reorder: get_crandom(reorder_cor)        _REORDER         _DUP_REORDER
    tabledist: get_crandom(delay_cor)        _DELAY           _DUP_DELAY
    slot: get_slot_next's draw               _SLOT, draw k for the k-th slot of the link
    init_crandom (each correlation's seed)   _INIT: delay, loss, dup, reorder, corrupt

What follows the kernel is the order of the calls and which calls step which state: per
message, the duplicate draw, then the original's loss draw (count = 1 + dup − lost: a
duplicated packet that is "lost" still goes once, and ``loss 100% duplicate 10%``
passes 10 %); a clone exists iff count = 2; the original's corrupt draw; the queue
limit; then the clone passes netem_enqueue whole (its own loss draw, stepping the loss
chain or correlation, its corrupt draw, reorder and delay draws) *before* the original's
reorder and delay draws. Each correlation state (get_crandom's ``last``) and each loss
chain advances only on the calls the kernel makes: none for a packet already dropped,
none for P = 0 (``q->loss && …``, ``if (sigma == 0) return mu``), the delay correlation
only for packets that go through the delay (survivors and clones, not reordered ones).
A correlation state is seeded from _INIT, which the kernel's ``seed`` does not do
(init_crandom uses get_random_u32): here one seed fixes everything, correlations included.

Time. Send times are integer ns, ``rint(m·1e9/rate_hz)``; the kernel's time_to_send is
send time + tabledist (+ the rate's serialisation, queued behind the last packet of the
tfifo); a packet leaves at max(time_to_send, the dequeue that finds it due) — at once for
a negative delay or a reordered packet — and with slots only inside a slot. The queue
holds every packet not yet gone; a packet due at exactly the instant of an enqueue has
gone before it (the watchdog fires first). A message's size on the wire is
:func:`wire_bytes`. Everything that needs the queue's history (slots, a limit that a
queue actually reaches, rate mixed with other cases) runs in :mod:`network.shim.qdisc`,
an event-by-event simulation; the rest is vectorised here, with the same results
(tests/test_netem_kernel.py checks the two against each other).

Conditions (:func:`link_conditions`): network defaults, then every matching
``network.links`` entry in order, then, piecewise in time, every ``network.schedule``
entry covering the interval, in list order (later entries win). Message m falls in the
interval containing its send time m·T. A mapping (gemodel, loss_state, reorder, rate,
slot) is replaced as a whole, its unset keys taking their defaults. One loss model at a
time: an override that sets one of ``loss``, ``gemodel``, ``loss_state`` replaces the
others. A schedule boundary is not a ``tc qdisc change``: chains, correlation states and
the reorder counter carry on across it (tc would reset them), except that slots restart
at a boundary that changes them, as get_slot does.

Usable step: ``m + max(1, round(delay/T))`` (:func:`delay_steps`) for the earliest copy
that arrives uncorrupted; NEVER if none does.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any, Mapping

import numpy as np

from haptic_coop.network.shim.loss import GE_START, GI_START, chain_with_clones, ge_step, gi_step, random_loss
from haptic_coop.network.shim.netem import (
    INT_MAX,
    NSEC_PER_SEC,
    UINT32_MAX,
    complement_to_u32,
    crandom,
    crandom1,
    distribution_code,
    ms_to_ns,
    packet_time_ns,
    percent_to_u32,
    tabledist,
)
from haptic_coop.network.wire.codec import MAX_RUN_ID_CHARS, state_size

DEFAULT_CONDITIONS: dict[str, Any] = {
    "delay_ms": 1.0,
    "jitter_ms": 0.0,
    "jitter_distribution": "uniform",
    "jitter_correlation": 0.0,
    "jitter_correlation_mode": "netem",
    "loss": 0.0,
    "loss_correlation": 0.0,
    "gemodel": None,
    "loss_state": None,
    "duplicate": 0.0,
    "duplicate_correlation": 0.0,
    "corrupt": 0.0,
    "corrupt_correlation": 0.0,
    "reorder": None,
    "rate": None,
    "slot": None,
    "limit": 1000,  # tc's default (opt.limit = 1000)
}
CONDITION_KEYS = tuple(DEFAULT_CONDITIONS)
LOSS_MODELS = ("loss", "gemodel", "loss_state")
# Defaults of the mappings' optional keys, as tc/q_netem.c sets them. None where tc derives
# the value from another: gemodel r = 1 − p (since iproute2 90f0b587), loss_state p31 =
# 1 − p13, slot max_delay_ms = min_delay_ms; slot packets/bytes 0 = no limit (INT_MAX).
GEMODEL_DEFAULTS: dict[str, Any] = {"r": None, "one_minus_h": 100.0, "one_minus_k": 0.0}
LOSS_STATE_DEFAULTS: dict[str, Any] = {"p31": None, "p32": 0.0, "p23": 100.0, "p14": 0.0}
REORDER_DEFAULTS: dict[str, Any] = {"correlation": 0.0, "gap": 1}
RATE_DEFAULTS: dict[str, Any] = {"packet_overhead": 0, "cell_size": 0, "cell_overhead": 0}
SLOT_DEFAULTS: dict[str, Any] = {
    "min_delay_ms": None,
    "max_delay_ms": None,
    "distribution": None,
    "delay_ms": None,
    "jitter_ms": None,
    "packets": 0,
    "bytes": 0,
}
MAPPING_DEFAULTS = {
    "gemodel": GEMODEL_DEFAULTS,
    "loss_state": LOSS_STATE_DEFAULTS,
    "reorder": REORDER_DEFAULTS,
    "rate": RATE_DEFAULTS,
    "slot": SLOT_DEFAULTS,
}

# What netem counts as a packet's length (qdisc_pkt_len on an Ethernet interface) beyond the
# state message: Zenoh's framing of one express put on a declared key (18 bytes, measured:
# benchmarks/bench_wire_overhead.py), TCP with the timestamp option (32), IPv4 (20), the
# Ethernet header (14). The shim cannot know the run id (the reference computes schedules
# from the config alone), so it counts the longest one allowed.
ZENOH_FRAMING_BYTES = 18
WIRE_OVERHEAD_BYTES = ZENOH_FRAMING_BYTES + 32 + 20 + 14

# Purposes of the per-link random streams; never renumber (it would change every network).
_DELAY, _LOSS, _DUPLICATE, _GE_TRANSITION, _GE_LOSS, _DUP_DELAY, _DUP_LOSS, _INIT = range(8)
(_DUP_GE_TRANSITION, _CORRUPT, _DUP_CORRUPT, _CORRUPT_BIT, _DUP_CORRUPT_BIT, _REORDER, _DUP_REORDER, _SLOT) = range(
    8, 16
)
_INIT_DELAY, _INIT_LOSS, _INIT_DUP, _INIT_REORDER, _INIT_CORRUPT = range(5)
RANDOM, GEMODEL, LOSS_STATE = range(3)  # loss model codes per message

NEVER = np.iinfo(np.int64).max


def delay_steps(delay_ms, rate_hz: float):
    """Steps until a message sent with one-way delay ``delay_ms`` is usable: max(1, round(Td/T)).

    Works elementwise on arrays. Rounding is numpy's (half to even), everywhere the same.
    """
    return np.maximum(1, np.rint(np.asarray(delay_ms, dtype=float) * rate_hz / 1000.0)).astype(np.int64)


def wire_bytes(sender: int, steps) -> np.ndarray:
    """Length [bytes] netem counts for sender's messages of ``steps``: the encoded state (for a
    64-character run id) plus :data:`WIRE_OVERHEAD_BYTES`. Elementwise int64."""
    return state_size(MAX_RUN_ID_CHARS, sender, steps) + WIRE_OVERHEAD_BYTES


@dataclass(frozen=True)
class LinkSchedule:
    """Fate of messages 0 … n-1 on link src→dst (message m carries the sender's state of step m).

    delay_ms:     (n,) float, one-way delay of the earliest copy that arrives uncorrupted
                  (jitter, serialisation, queueing and slots included) [ms]; NaN if none does
    lost:         (n,) bool, no copy reaches the receiver (dropped by the loss model or a full queue)
    duplicated:   (n,) bool, two copies reach the receiver
    usable_step:  (n,) int64, first update that may use message m: m + max(1, round(d/T));
                  NEVER (past every step) when no copy arrives uncorrupted
    corrupt_bits: (n, 2) int64, per copy (original, clone): -1 if that copy does not arrive
                  corrupted, else the u32 that picks the bit the receiver flips
    reordered:    (n,) int8, copies that skipped the delay (netem reorder)
    overlimit:    (n,) bool, the message met a full queue (netem limit) and was dropped with its clone
    """

    src: int
    dst: int
    delay_ms: np.ndarray
    lost: np.ndarray
    duplicated: np.ndarray
    usable_step: np.ndarray
    corrupt_bits: np.ndarray
    reordered: np.ndarray
    overlimit: np.ndarray

    @property
    def corrupted(self) -> np.ndarray:
        """(n,) int8, copies that arrive corrupted (the receiver detects and drops them)."""
        return (self.corrupt_bits >= 0).sum(axis=1).astype(np.int8)


# ---------------------------------------------------------------- conditions


def _filled(key: str, value: Mapping[str, Any]) -> dict:
    """A mapping condition with its unset keys at their defaults (floats kept as given)."""
    out = dict(MAPPING_DEFAULTS[key])
    out.update({k: v for k, v in value.items() if v is not None})
    return out


def _apply(base: dict, override: Mapping[str, Any]) -> dict:
    """``base`` with every condition ``override`` sets (non-None) replacing it."""
    out = dict(base)
    for key in CONDITION_KEYS:
        value = override.get(key)
        if value is not None:
            out[key] = _filled(key, value) if key in MAPPING_DEFAULTS else value
    # One loss model at a time: the ones the override sets replace the inherited ones.
    models = [k for k in LOSS_MODELS if override.get(k) is not None]
    if models:
        for key in LOSS_MODELS:
            if key not in models:
                out[key] = DEFAULT_CONDITIONS[key]
    return out


def _matches(entry: Mapping[str, Any], src: int, dst: int) -> bool:
    return entry.get("src") in (None, src) and entry.get("dst") in (None, dst)


def link_conditions(network: Mapping[str, Any], src: int, dst: int) -> list[tuple[float, float, dict]]:
    """The conditions of link src→dst over time: [(start_s, end_s, conditions), …].

    Intervals are [start_s, end_s), contiguous from 0 to inf, adjacent equal ones merged;
    ``conditions`` has every key of :data:`CONDITION_KEYS` (a mapping condition a full dict or None).
    """
    base = _apply(dict(DEFAULT_CONDITIONS), {k: network.get(k) for k in CONDITION_KEYS})
    for link in network.get("links") or ():
        if link.get("src") == src and link.get("dst") == dst:
            base = _apply(base, link)
    entries = [e for e in (network.get("schedule") or ()) if _matches(e, src, dst)]
    cuts = sorted(
        {
            0.0,
            *(float(e["start_s"]) for e in entries),
            *(float(e["end_s"]) for e in entries if e.get("end_s") is not None),
        }
    )
    cuts.append(float("inf"))
    out: list[tuple[float, float, dict]] = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=False):
        cond = base
        for e in entries:
            end = float("inf") if e.get("end_s") is None else float(e["end_s"])
            if float(e["start_s"]) <= a and b <= end:
                cond = _apply(cond, e)
        if out and out[-1][2] == cond:
            out[-1] = (out[-1][0], b, cond)
        else:
            out.append((a, b, cond))
    return out


def _first_step(t_s: float, rate_hz: float) -> int:
    """First step m whose send time m·T is >= t_s (a tolerance absorbs t_s·rate's rounding)."""
    if t_s == float("inf"):
        return np.iinfo(np.int64).max
    return int(np.ceil(t_s * rate_hz - 1e-9))


def _u32(percent) -> int:
    return int(percent_to_u32(percent))


def _kernel_units(c: Mapping[str, Any]) -> dict[str, int]:
    """One interval's conditions as netem holds them: u32 probabilities, ns, bytes/s (see tc/q_netem.c)."""
    k = {
        "mu": int(ms_to_ns(c["delay_ms"])),
        "sigma": min(int(ms_to_ns(c["jitter_ms"])), INT_MAX),  # netem_change caps jitter at INT_MAX
        "dist": distribution_code(c["jitter_distribution"]),
        "delay_rho": _u32(c["jitter_correlation"]),
        "high_bits": int(c["jitter_correlation_mode"] == "high_bits"),
        "kind": RANDOM,
        "loss_thr": _u32(c["loss"]),
        "loss_rho": _u32(c["loss_correlation"]),
        "dup_thr": _u32(c["duplicate"]),
        "dup_rho": _u32(c["duplicate_correlation"]),
        "corrupt_thr": _u32(c["corrupt"]),
        "corrupt_rho": _u32(c["corrupt_correlation"]),
        "limit": int(c["limit"]),
    }
    ge = c["gemodel"]
    if ge is not None:
        p = float(ge["p"])
        k["kind"], k["loss_thr"] = GEMODEL, 0
        k["ge_p"] = _u32(p)
        k["ge_r"] = int(complement_to_u32(p)) if ge["r"] is None else _u32(ge["r"])
        k["ge_h"] = UINT32_MAX - _u32(ge["one_minus_h"])  # tc: "netem option is 1-h but kernel expects h"
        k["ge_k1"] = _u32(ge["one_minus_k"])
    gi = c["loss_state"]
    if gi is not None:
        p13 = float(gi["p13"])
        k["kind"], k["loss_thr"] = LOSS_STATE, 0
        k["gi_a1"] = _u32(p13)
        k["gi_a2"] = int(complement_to_u32(p13)) if gi["p31"] is None else _u32(gi["p31"])
        k["gi_a3"], k["gi_a4"], k["gi_a5"] = _u32(gi["p32"]), _u32(gi["p14"]), _u32(gi["p23"])
    ro = c["reorder"]
    if ro is not None and float(ro["percent"]) > 0:
        # tc: a reorder probability with gap 0 means gap 1; without one there is no reordering
        k["reorder_thr"], k["reorder_rho"], k["gap"] = _u32(ro["percent"]), _u32(ro["correlation"]), max(1, ro["gap"])
    rate = c["rate"]
    if rate is not None:
        k["rate"] = int(float(rate["bits_per_s"]) / 8)  # tc's get_rate64: bits/s → bytes/s, truncated
        k["packet_overhead"], k["cell_size"] = int(rate["packet_overhead"]), int(rate["cell_size"])
        k["cell_overhead"] = int(rate["cell_overhead"])
    return k


_PER_MESSAGE = (
    ("mu", 0),
    ("sigma", 0),
    ("dist", 0),
    ("delay_rho", 0),
    ("high_bits", 0),
    ("kind", RANDOM),
    ("loss_thr", 0),
    ("loss_rho", 0),
    ("ge_p", 0),
    ("ge_r", 0),
    ("ge_h", 0),
    ("ge_k1", 0),
    ("gi_a1", 0),
    ("gi_a2", 0),
    ("gi_a3", 0),
    ("gi_a4", 0),
    ("gi_a5", 0),
    ("dup_thr", 0),
    ("dup_rho", 0),
    ("corrupt_thr", 0),
    ("corrupt_rho", 0),
    ("reorder_thr", 0),
    ("reorder_rho", 0),
    ("gap", 0),
    ("rate", 0),
    ("packet_overhead", 0),
    ("cell_size", 0),
    ("cell_overhead", 0),
    ("limit", 0),
)


@dataclass
class Link:
    """One link's per-message conditions in kernel units, its slot changes and its random streams.

    Every array is (n,) int64, message m taking the interval containing m·T (see
    :data:`_PER_MESSAGE` for the names). ``slots``: [(t_ns, SlotConfig or None), …], the
    slot configuration from t_ns on, in time order, starting at 0. ``now``: (n,) send
    times [ns]; ``size``: (n,) bytes on the wire.
    """

    seed: int
    src: int
    dst: int
    n: int
    now: np.ndarray
    size: np.ndarray
    slots: list[tuple[int, SlotConfig | None]]
    a: dict[str, np.ndarray]
    const: dict[str, int | None]  # per name, the value when the whole link has one, else None
    _cache: dict

    def off(self, name: str) -> bool:
        """True if ``a[name]`` is 0 on every message (known without looking at the array)."""
        return self.const[name] == 0

    def draws(self, purpose: int, n: int | None = None) -> np.ndarray:
        """Draws 0 … n-1 of ``purpose`` on this link (n defaults to the message count); cached."""
        n = self.n if n is None else n
        got = self._cache.get(purpose)
        if got is None or got.shape[0] < n:
            got = draws(self.seed, self.src, self.dst, purpose, n)
            self._cache[purpose] = got
        return got[:n]

    def init(self, which: int, rho: np.ndarray | None = None) -> int:
        """The seeded initial state of one correlation (init_crandom's get_random_u32); 0,
        without drawing, when ``rho`` (the correlation of every call) is all zero."""
        if rho is not None and not rho.any():
            return 0
        return int(self.draws(_INIT, 5)[which])


@dataclass(frozen=True)
class SlotConfig:
    """get_slot's configuration in kernel units: ns, packets, bytes (0 packets/bytes is INT_MAX there)."""

    min_delay: int
    max_delay: int
    dist: int | None  # a table's distribution code for the distribution form, None for min/max
    dist_delay: int
    dist_jitter: int
    max_packets: int
    max_bytes: int


def _slot_units(slot: Mapping[str, Any] | None) -> SlotConfig | None:
    """A slot configuration as get_slot stores it, or None when slots are off (no delay at all)."""
    if slot is None:
        return None
    packets = int(slot["packets"]) or INT_MAX
    nbytes = int(slot["bytes"]) or INT_MAX
    if slot["distribution"] is not None:
        jitter = min(int(ms_to_ns(slot["jitter_ms"])), INT_MAX)
        delay = int(ms_to_ns(slot["delay_ms"]))
        cfg = SlotConfig(0, 0, distribution_code(slot["distribution"]), delay, jitter, packets, nbytes)
    else:
        lo = int(ms_to_ns(slot["min_delay_ms"]))
        hi = lo if slot["max_delay_ms"] is None else int(ms_to_ns(slot["max_delay_ms"]))
        cfg = SlotConfig(lo, hi, None, 0, 0, packets, nbytes)
    return cfg if (cfg.min_delay | cfg.max_delay | cfg.dist_jitter) else None


def _link(network: Mapping[str, Any], src: int, dst: int, n: int, rate_hz: float) -> Link:
    segments = link_conditions(network, src, dst)
    slots: list[tuple[int, SlotConfig | None]] = []
    spans = []
    for start, end, c in segments:
        s = _slot_units(c["slot"])
        if not slots or slots[-1][1] != s:
            slots.append((int(round(start * NSEC_PER_SEC)), s))
        lo, hi = min(_first_step(start, rate_hz), n), min(_first_step(end, rate_hz), n)
        if lo < hi:
            spans.append((lo, hi, _kernel_units(c)))
    a: dict[str, np.ndarray] = {}
    const: dict[str, int | None] = {}
    for name, fill in _PER_MESSAGE:
        values = [u.get(name, fill) for _, _, u in spans]
        if all(v == values[0] for v in values):  # the common case: one value on the whole link
            const[name] = v = values[0] if values else fill
            a[name] = _constant(n, v)
            continue
        arr = np.full(n, fill, dtype=np.int64)
        for (lo, hi, _), v in zip(spans, values, strict=True):
            arr[lo:hi] = v
        a[name], const[name] = arr, None
    needs_size = const["rate"] != 0 or any(s is not None for _, s in slots)
    size = wire_bytes(src, np.arange(n)) if needs_size else _constant(n, 0)
    seed = int(network.get("seed", 0) or 0)
    return Link(seed, int(src), int(dst), n, _send_times(n, float(rate_hz)), size, slots, a, const, {})


@lru_cache(maxsize=64)
def _constant(n: int, value: int) -> np.ndarray:
    """A read-only (n,) int64 of one value (shared between links)."""
    out = np.full(n, value, dtype=np.int64)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _send_times(n: int, rate_hz: float) -> np.ndarray:
    """Send times of messages 0 … n-1 [ns]: rint(m·1e9/rate_hz), read-only (shared between links)."""
    out = np.rint(np.arange(n) * (NSEC_PER_SEC / rate_hz)).astype(np.int64)
    out.setflags(write=False)
    return out


# ---------------------------------------------------------------- draws


def draws(seed: int, src: int, dst: int, purpose: int, n: int) -> np.ndarray:
    """Draws 0 … n-1 (u32 values in int64) of one purpose's stream on link src→dst; (n,)."""
    key = np.random.SeedSequence([int(seed), int(src), int(dst), int(purpose)]).generate_state(2, np.uint64)
    raw = np.random.Philox(key=key).random_raw(n) if n else np.zeros(0, np.uint64)
    return (np.asarray(raw, dtype=np.uint64) >> np.uint64(32)).astype(np.int64)


# ---------------------------------------------------------------- the fate of every copy


@dataclass
class Fates:
    """What happened to each copy, per message (n,) each: ``o_*`` the original, ``c_*`` the clone.

    *_out: the copy leaves the queue for the receiver; *_dep: when [ns, valid where *_out];
    *_bit: -1, or the u32 picking the bit to flip where the copy leaves corrupted;
    *_reordered: the copy skipped the delay; overlimit: the message met a full queue.
    """

    o_out: np.ndarray
    c_out: np.ndarray
    o_dep: np.ndarray
    c_dep: np.ndarray
    o_bit: np.ndarray
    c_bit: np.ndarray
    o_reordered: np.ndarray
    c_reordered: np.ndarray
    overlimit: np.ndarray


def _zip2(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(2n,) with first[m] at 2m and second[m] at 2m+1: two packets of message m in call order."""
    out = np.empty(2 * first.shape[0], dtype=np.result_type(first, second))
    out[0::2], out[1::2] = first, second
    return out


def _duplicates(k: Link) -> np.ndarray:
    thr = k.a["dup_thr"]
    if k.off("dup_thr") or not thr.any():
        return np.zeros(k.n, dtype=bool)
    rho = k.a["dup_rho"] if k.off("dup_rho") else np.where(thr != 0, k.a["dup_rho"], 0)
    u = crandom(k.draws(_DUPLICATE), rho, k.init(_INIT_DUP, rho))
    return (thr != 0) & (thr >= u)


def _losses(k: Link, dup: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Loss decisions of every original and of every clone that comes to exist (no full queue)."""
    a, n, zeros = k.a, k.n, np.zeros(k.n, dtype=np.int64)
    clones = bool(dup.any())
    lost_o, lost_c = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    kind = a["kind"]
    thr = a["loss_thr"] if k.const["kind"] == RANDOM else np.where(kind == RANDOM, a["loss_thr"], 0)
    if not k.off("loss_thr") and thr.any():
        rho = a["loss_rho"] if k.off("loss_rho") else np.where(thr != 0, a["loss_rho"], 0)
        lost_o, lost_c = random_loss(
            k.draws(_LOSS), k.draws(_DUP_LOSS) if clones else None, thr, rho, dup, k.init(_INIT_LOSS, rho)
        )
    if k.const["kind"] == RANDOM:
        return lost_o, lost_c
    ge = kind == GEMODEL
    if ge.any():
        ge_prm = (a["ge_p"], a["ge_r"], a["ge_h"], a["ge_k1"])
        ge_cl = (k.draws(_DUP_GE_TRANSITION), k.draws(_DUP_LOSS)) if clones else (zeros, zeros)
        lo, lc = chain_with_clones(
            ge_step, 2, GE_START, ge, dup, (k.draws(_GE_TRANSITION), k.draws(_GE_LOSS), *ge_prm), (*ge_cl, *ge_prm)
        )
        lost_o |= lo
        lost_c |= lc
    gi = kind == LOSS_STATE
    if gi.any():
        gi_prm = (a["gi_a1"], a["gi_a2"], a["gi_a3"], a["gi_a4"], a["gi_a5"])
        gi_cl = k.draws(_DUP_LOSS) if clones else zeros
        lo, lc = chain_with_clones(gi_step, 4, GI_START, gi, dup, (k.draws(_LOSS), *gi_prm), (gi_cl, *gi_prm))
        lost_o |= lo
        lost_c |= lc
    return lost_o, lost_c


def _corrupts(k: Link, o_on: np.ndarray, c_on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corrupt decisions, original before clone (the clone is enqueued after its original's draw)."""
    thr, rho = k.a["corrupt_thr"], k.a["corrupt_rho"]
    if k.off("corrupt_thr") or not thr.any():
        return np.zeros(k.n, dtype=bool), np.zeros(k.n, dtype=bool)
    clones = bool(c_on.any())
    uo = k.draws(_CORRUPT)
    uc = k.draws(_DUP_CORRUPT) if clones else np.zeros(k.n, dtype=np.int64)
    on_o, on_c = o_on & (thr != 0), c_on & (thr != 0)
    if not k.off("corrupt_rho") and (rho[on_o | on_c] != 0).any():
        calls = _zip2(on_o, on_c)
        c = crandom(_zip2(uo, uc), np.where(calls, _zip2(rho, rho), 0), k.init(_INIT_CORRUPT))
        uo, uc = c[0::2], c[1::2]
    return on_o & (thr >= uo), on_c & (thr >= uc)


def _reorders(k: Link, o_on: np.ndarray, c_on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which packets skip the delay, in the kernel's enqueue order (a clone before its original).

    netem_enqueue: delayed iff gap == 0, or counter < gap − 1, or reorder < get_crandom;
    counter counts delayed packets and restarts at 0 with each reordered one.
    """
    gap = k.a["gap"]
    if k.off("gap") or not gap.any():
        return np.zeros(k.n, dtype=bool), np.zeros(k.n, dtype=bool)
    exists = _zip2(c_on, o_on)
    events = np.flatnonzero(exists)
    msg = events // 2
    g, thr, rho = gap[msg], k.a["reorder_thr"][msg], k.a["reorder_rho"][msg]
    u = np.where(events % 2 == 0, k.draws(_DUP_REORDER)[msg], k.draws(_REORDER)[msg])
    out = np.zeros(events.shape[0], dtype=bool)
    if not (rho[g != 0] != 0).any():
        # Uncorrelated: a candidate (u <= thr) is reordered iff gap − 1 delayed packets came
        # since the last reordered one; only candidates need looking at.
        last = -1
        gl = g.tolist()
        for e in np.flatnonzero((g != 0) & (u <= thr)).tolist():
            if e - last >= gl[e]:
                out[e] = True
                last = e
    else:
        state, counter = k.init(_INIT_REORDER), 0
        for e, (ge, te, re, ue) in enumerate(zip(g.tolist(), thr.tolist(), rho.tolist(), u.tolist(), strict=True)):
            if ge == 0 or counter < ge - 1:
                counter += 1
                continue
            c, state = crandom1(ue, re, state)
            if te < c:
                counter += 1
            else:
                out[e], counter = True, 0
    flat = np.zeros(2 * k.n, dtype=bool)
    flat[events] = out
    return flat[1::2], flat[0::2]


def _delays(k: Link, o_del: np.ndarray, c_del: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tabledist of every delayed packet [ns], a clone's call before its original's."""
    a = k.a
    mu, sigma, dist, rho = a["mu"], a["sigma"], a["dist"], a["delay_rho"]
    if k.off("sigma") or not sigma.any():
        return mu, mu
    clones = bool(c_del.any())
    uo = k.draws(_DELAY)
    uc = k.draws(_DUP_DELAY) if clones else np.zeros(k.n, dtype=np.int64)
    on_o, on_c = o_del & (sigma != 0), c_del & (sigma != 0)
    if not k.off("delay_rho") and (rho[on_o | on_c] != 0).any():
        calls = _zip2(on_c, on_o)
        c = crandom(_zip2(uc, uo), np.where(calls, _zip2(rho, rho), 0), k.init(_INIT_DELAY))
        uc, uo = c[0::2], c[1::2]
    high = False if k.off("high_bits") else a["high_bits"] != 0
    return tabledist(mu, sigma, uo, dist, high), (tabledist(mu, sigma, uc, dist, high) if clones else mu)


def _departures(k: Link, o_del, c_del, o_d, c_d) -> tuple[np.ndarray, np.ndarray] | None:
    """When each packet leaves [ns], or None when only the queue simulation can tell."""
    now, a = k.now, k.a
    rate = a["rate"]
    o_dep = now + np.maximum(o_d, 0)  # a negative delay: at once
    if not o_del.all():
        o_dep = np.where(o_del, o_dep, now)  # reordered (or gone): at once
    c_dep = np.where(c_del, now + np.maximum(c_d, 0), now) if c_del.any() else now
    if k.off("rate") or not rate.any():
        return o_dep, c_dep
    # Rate: time_to_send = max(the tfifo's last time_to_send, now + delay) + packet_time. That
    # is a max-plus recursion over the delayed packets in enqueue order, solved with a running
    # maximum, provided every delayed packet is under a rate and no delay is negative (else
    # the kernel's "last" may be gone or the clip differs: the simulation handles it).
    delayed = _zip2(c_del, o_del)
    events = np.flatnonzero(delayed)
    msg = events // 2
    d = np.where(events % 2 == 0, c_d[msg], o_d[msg])
    if not (rate[msg] > 0).all() or (d < 0).any():
        return None
    pt = packet_time_ns(k.size[msg], rate[msg], a["packet_overhead"][msg], a["cell_size"][msg], a["cell_overhead"][msg])
    cum = np.cumsum(pt)
    tts = cum + np.maximum.accumulate(now[msg] + d - (cum - pt))
    flat = np.zeros(2 * k.n, dtype=np.int64)
    flat[events] = tts
    return np.where(o_del, flat[1::2], o_dep), np.where(c_del, flat[0::2], c_dep)


def _queue_fits(k: Link, o_on, c_on, o_dep, c_dep) -> bool:
    """True iff no message met a full queue: at each enqueue, the copies of earlier messages
    not yet gone (departure > now) number fewer than the limit."""
    now, limit = k.now, k.a["limit"]
    # Cheap bound first: a copy still queued at now_m was sent less than the longest delay
    # before, so at most (copies per message) · (messages in that window) are queued.
    clones = bool(c_on.any())
    longest = int((o_dep - now).max(initial=0))  # over every message, gone or not: still a bound
    if clones:
        longest = max(longest, int((c_dep - now).max(initial=0)))
    spacing = max(int(now[1] - now[0]) - 1, 1) if k.n > 1 else 1  # rint(m·T): neighbours differ by >= T − 1
    least = int(limit.min()) if k.const["limit"] is None else k.const["limit"]
    if (1 + clones) * (longest // spacing + 1) < least:
        return True
    deps = np.sort(np.concatenate([o_dep[o_on], c_dep[c_on]]))
    gone_by = np.searchsorted(deps, now, side="right")  # copies of any message gone by now_m
    own = (o_on & (o_dep == now)).astype(np.int64) + (c_on & (c_dep == now))  # message m's, gone at once
    copies = o_on.astype(np.int64) + c_on
    before = np.cumsum(copies) - copies
    qlen = before - (gone_by - own)
    return not (o_on & (qlen >= limit)).any()


def _vector_fates(k: Link) -> Fates | None:
    """Every copy's fate, vectorised stage by stage in netem_enqueue's order; None if the
    link needs the queue simulation (slots, a full queue, rate beyond the max-plus case)."""
    if any(s is not None for _, s in k.slots):
        return None
    dup = _duplicates(k)
    lost_o, lost_c = _losses(k, dup)
    o_on = ~lost_o | dup  # count = 1 + dup − lost >= 1: the original goes on
    c_on = dup & ~lost_o & ~lost_c  # count = 2 made a clone, and it survived its own loss draw
    o_cor, c_cor = _corrupts(k, o_on, c_on)
    o_re, c_re = _reorders(k, o_on, c_on)
    o_del, c_del = o_on & ~o_re, c_on & ~c_re
    o_d, c_d = _delays(k, o_del, c_del)
    deps = _departures(k, o_del, c_del, o_d, c_d)
    if deps is None or not _queue_fits(k, o_on, c_on, *deps):
        return None
    o_bit = np.where(o_cor, k.draws(_CORRUPT_BIT), -1) if o_cor.any() else np.full(k.n, -1, dtype=np.int64)
    c_bit = np.where(c_cor, k.draws(_DUP_CORRUPT_BIT), -1) if c_cor.any() else np.full(k.n, -1, dtype=np.int64)
    return Fates(o_on, c_on, deps[0], deps[1], o_bit, c_bit, o_re, c_re, np.zeros(k.n, dtype=bool))


def link_fates(network: Mapping[str, Any], src: int, dst: int, n_messages: int, rate_hz: float, exact: bool = False):
    """(Link, Fates) of link src→dst; ``exact`` forces the event-by-event queue simulation."""
    from haptic_coop.network.shim.qdisc import simulate

    k = _link(network, src, dst, int(n_messages), rate_hz)
    fates = None if exact else _vector_fates(k)
    return k, (simulate(k) if fates is None else fates)


def link_schedule(network: Mapping[str, Any], src: int, dst: int, n_messages: int, rate_hz: float) -> LinkSchedule:
    """Every decision for link src→dst over ``n_messages`` messages, from the resolved ``network`` config."""
    k, f = link_fates(network, src, dst, n_messages, rate_hz)
    return played_out(schedule_of(k, f, rate_hz), playout_steps(network, rate_hz))


def playout_steps(network: Mapping[str, Any], rate_hz: float) -> int:
    """The receivers' jitter buffer ``network.playout_ms`` in steps, round(P/T) (0: none)."""
    return int(round(float(network.get("playout_ms", 0.0)) * float(rate_hz) / 1000.0))


def played_out(sched: LinkSchedule, steps: int) -> LinkSchedule:
    """``sched`` behind a receiver's jitter buffer of ``steps``: message m is usable from
    max(its own usable step, m + steps), so every message that arrives within the buffer is used
    at exactly m + steps, in order, none superseded (one that arrives later is used when it
    arrives, as without a buffer). Unchanged for 0, and for messages the network delays longer."""
    if steps <= 0:
        return sched
    usable = sched.usable_step
    buffered = np.where(usable < NEVER, np.maximum(usable, _steps(len(usable)) + steps), usable)
    return replace(sched, usable_step=buffered)


def schedule_of(k: Link, f: Fates, rate_hz: float) -> LinkSchedule:
    """The receiver's view of a link's fates: the earliest uncorrupted copy decides."""
    n = k.n
    clones, corrupt = bool(f.c_out.any()), bool((f.o_bit >= 0).any() or (f.c_bit >= 0).any())
    if clones or corrupt:
        ok_o = f.o_out & (f.o_bit < 0)
        ok_c = f.c_out & (f.c_bit < 0)
        usable = ok_o | ok_c
        arrive = np.minimum(np.where(ok_o, f.o_dep, NEVER), np.where(ok_c, f.c_dep, NEVER))
        arrive = np.where(usable, arrive, k.now)
        bits = np.stack([np.where(f.o_out, f.o_bit, -1), np.where(f.c_out, f.c_bit, -1)], axis=1)
    else:
        usable, arrive = f.o_out, f.o_dep
        bits = _no_bits(n)
    delay_ms = (arrive - k.now) / 1e6
    usable_step = _steps(n) + delay_steps(delay_ms, rate_hz)
    if not usable.all():
        delay_ms[~usable] = np.nan
        usable_step[~usable] = NEVER
    if k.off("gap"):
        reordered = np.zeros(n, dtype=np.int8)
    else:
        reordered = ((f.o_out & f.o_reordered).astype(np.int8) + (f.c_out & f.c_reordered)).astype(np.int8)
    lost = (~f.o_out & ~f.c_out) if clones else ~f.o_out
    duplicated = (f.o_out & f.c_out) if clones else np.zeros(n, dtype=bool)
    return LinkSchedule(k.src, k.dst, delay_ms, lost, duplicated, usable_step, bits, reordered, f.overlimit)


@lru_cache(maxsize=8)
def _steps(n: int) -> np.ndarray:
    """0 … n-1, int64, read-only (shared between links)."""
    out = np.arange(n, dtype=np.int64)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def _no_bits(n: int) -> np.ndarray:
    """A read-only (n, 2) of -1: no copy corrupted (shared, as most links have none)."""
    out = np.full((n, 2), -1, dtype=np.int64)
    out.setflags(write=False)
    return out


def used_steps(schedule: LinkSchedule, n_steps: int) -> np.ndarray:
    """For each update k = 0 … n_steps, the newest message m with usable_step[m] <= k; -1 if none.

    Shape (n_steps + 1,), int64. Row 0 is the initial state (no update), always -1.
    This is what the receiver holds when it runs update k: "newest usable by step".
    """
    newest = np.full(n_steps + 1, -1, dtype=np.int64)
    ok = schedule.usable_step <= n_steps
    np.maximum.at(newest, schedule.usable_step[ok], np.nonzero(ok)[0])
    return np.maximum.accumulate(newest)


def constant_link(network: Mapping[str, Any], src: int, dst: int, rate_hz: float) -> tuple[int, float] | None:
    """(usable offset [steps], delay [ms]) if every message of link src→dst has the same fate for the
    whole run: message m usable at m + offset, never lost, duplicated, corrupted or reordered;
    None otherwise (jitter, any loss model, duplicate, corrupt, reorder, rate, slot, a schedule, or
    a delay long enough to fill netem's queue to its limit).

    Such a link needs no per-message arrays (an inbox's memory does not grow with the run's
    duration); the offset and delay are the shim's own, taken from its schedule of message 0.
    """
    segments = link_conditions(network, src, dst)
    if len(segments) != 1:
        return None
    c = segments[0][2]
    if c["jitter_ms"] or c["loss"] or c["duplicate"] or c["corrupt"]:
        return None
    if any(c[k] is not None for k in ("gemodel", "loss_state", "reorder", "rate", "slot")):
        return None
    in_queue = float(c["delay_ms"]) * float(rate_hz) / 1000.0 + 1.0  # packets netem holds at once
    if in_queue >= int(c["limit"]):
        return None
    first = link_schedule(network, src, dst, 1, rate_hz)
    return int(first.usable_step[0]), float(first.delay_ms[0])
