"""The netem-like shim: per directed link, the fate of every message as a pure function.

Message m on link src→dst carries the sender's state of step m. Its fate — delay (jitter
included), lost or not, duplicated or not — is a pure function of (network.seed, src, dst,
m, the link's conditions), so the reference simulator computes exactly what a receiver's
:class:`network.inbox.Inbox` does, without any messages, and one seed gives one network.

Randomness is counter-based: each purpose (delay, loss, duplicate, …) of each link has its
own numpy Philox stream keyed by SeedSequence([seed, src, dst, purpose]); message m uses
draw m of each stream (word m % 4 of Philox block m // 4). The decisions of message m
therefore never depend on how many messages are computed, nor on other purposes' draws.
Correlation and Gilbert–Elliott carry state from message to message; that state is a
function of the same draws, computed for the whole link at once.

Conditions (:func:`link_conditions`): network defaults, then every matching
``network.links`` entry in order, then, piecewise in time, every ``network.schedule``
entry covering the interval, in list order (later entries win). Message m falls in the
interval containing its send time m·T. An override that sets ``loss`` replaces an
inherited ``gemodel`` and vice versa (one loss model at a time, so ``loss: 100`` is an
outage on any link).

Semantics, as netem's (see :mod:`network.netem`, :mod:`network.loss`):

* delay: ``tabledist(delay_ms, jitter_ms, correlated draw, distribution)``, clipped at 0
  (a message cannot arrive before it is sent; netem sends a negative delay at once).
* duplication: a duplicated, not-lost message gets a second copy that passes the shim again:
  its own loss decision (uncorrelated, with the current loss probability: the random
  loss percentage, or the Gilbert–Elliott state's) and its own uncorrelated delay draw.
  The message is usable at the earliest surviving copy; ``delay_ms`` is that copy's
  delay; ``duplicated`` means both copies reach the receiver (it sees, and counts, the
  later one as a duplicate). One deliberate departure from netem: netem counts
  ``1 + duplicated − lost`` copies, so a duplicated packet that its loss decision drops
  still goes through once and ``loss 100% duplicate 10%`` passes 10 %. Here a lost
  message is lost, whatever the duplicate draw, so an outage (``loss: 100``) is one.
* usable step: ``m + max(1, round(delay/T))`` (:func:`delay_steps`); NEVER if lost.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from network.shim.loss import below, gilbert_elliott_loss, random_loss
from network.shim.netem import crandom, distribution_code, percent_to_u32, tabledist

CONDITION_KEYS = (
    "delay_ms",
    "jitter_ms",
    "jitter_distribution",
    "jitter_correlation",
    "loss",
    "loss_correlation",
    "gemodel",
    "duplicate",
)
DEFAULT_CONDITIONS: dict[str, Any] = {
    "delay_ms": 1.0,
    "jitter_ms": 0.0,
    "jitter_distribution": "uniform",
    "jitter_correlation": 0.0,
    "loss": 0.0,
    "loss_correlation": 0.0,
    "gemodel": None,
    "duplicate": 0.0,
}
GEMODEL_DEFAULTS = {"r": 100.0, "one_minus_h": 100.0, "one_minus_k": 0.0}

# Purposes of the per-link random streams; never renumber (it would change every network).
_DELAY, _LOSS, _DUPLICATE, _GE_TRANSITION, _GE_LOSS, _DUP_DELAY, _DUP_LOSS, _INIT = range(8)


def delay_steps(delay_ms, rate_hz: float):
    """Steps until a message sent with one-way delay ``delay_ms`` is usable: max(1, round(Td/T)).

    Works elementwise on arrays. Rounding is numpy's (half to even), everywhere the same.
    """
    return np.maximum(1, np.rint(np.asarray(delay_ms, dtype=float) * rate_hz / 1000.0)).astype(np.int64)


@dataclass(frozen=True)
class LinkSchedule:
    """Fate of messages 0 … n-1 on link src→dst (message m carries the sender's state of step m).

    delay_ms:     (n,) float, the drawn one-way delay (jitter included) of the earliest
                  surviving copy [ms]; for a lost message, the first copy's draw
    lost:         (n,) bool, no copy reaches the receiver
    duplicated:   (n,) bool, two copies reach the receiver
    usable_step:  (n,) int64, first update that may use message m: m + max(1, round(d/T));
                  NEVER (past every step) for a lost message.
    """

    src: int
    dst: int
    delay_ms: np.ndarray
    lost: np.ndarray
    duplicated: np.ndarray
    usable_step: np.ndarray


NEVER = np.iinfo(np.int64).max


# ---------------------------------------------------------------- conditions


def _gemodel(ge: Mapping[str, Any] | None) -> dict | None:
    if ge is None:
        return None
    out = dict(GEMODEL_DEFAULTS)
    out.update({k: float(v) for k, v in ge.items() if v is not None})
    return out


def _apply(base: dict, override: Mapping[str, Any]) -> dict:
    """``base`` with every condition ``override`` sets (non-None) replacing it."""
    out = dict(base)
    for key in CONDITION_KEYS:
        value = override.get(key)
        if value is not None:
            out[key] = _gemodel(value) if key == "gemodel" else value
    # One loss model at a time: the override's replaces the inherited one.
    if override.get("loss") is not None and override.get("gemodel") is None:
        out["gemodel"] = None
    if override.get("gemodel") is not None and override.get("loss") is None:
        out["loss"] = 0.0
    return out


def _matches(entry: Mapping[str, Any], src: int, dst: int) -> bool:
    return entry.get("src") in (None, src) and entry.get("dst") in (None, dst)


def link_conditions(network: Mapping[str, Any], src: int, dst: int) -> list[tuple[float, float, dict]]:
    """The conditions of link src→dst over time: [(start_s, end_s, conditions), …].

    Intervals are [start_s, end_s), contiguous from 0 to inf, adjacent equal ones merged;
    ``conditions`` has every key of :data:`CONDITION_KEYS` (``gemodel`` a full dict or None).
    """
    base = dict(DEFAULT_CONDITIONS)
    base = _apply(base, {k: network.get(k) for k in CONDITION_KEYS})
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


def _per_message(segments, n: int, rate_hz: float) -> dict[str, np.ndarray]:
    """Condition arrays, shape (n,) each, message m taking the segment containing m·T."""
    p = {
        k: np.zeros(n)
        for k in (
            "delay_ms",
            "jitter_ms",
            "jitter_correlation",
            "loss",
            "loss_correlation",
            "duplicate",
            "ge_p",
            "ge_r",
            "ge_1h",
            "ge_1k",
        )
    }
    p["dist"] = np.zeros(n, dtype=np.int8)
    p["ge"] = np.zeros(n, dtype=bool)
    for a, b, c in segments:
        lo, hi = min(_first_step(a, rate_hz), n), min(_first_step(b, rate_hz), n)
        if lo >= hi:
            continue
        sl = slice(lo, hi)
        for key in ("delay_ms", "jitter_ms", "jitter_correlation", "loss", "loss_correlation", "duplicate"):
            p[key][sl] = float(c[key])
        p["dist"][sl] = distribution_code(c["jitter_distribution"])
        ge = c["gemodel"]
        if ge is not None:
            p["ge"][sl] = True
            p["ge_p"][sl], p["ge_r"][sl] = ge["p"], ge["r"]
            p["ge_1h"][sl], p["ge_1k"][sl] = ge["one_minus_h"], ge["one_minus_k"]
    return p


# ---------------------------------------------------------------- draws


def draws(seed: int, src: int, dst: int, purpose: int, n: int) -> np.ndarray:
    """Draws 0 … n-1 (u32 values in int64) of one purpose's stream on link src→dst; (n,)."""
    key = np.random.SeedSequence([int(seed), int(src), int(dst), int(purpose)]).generate_state(2, np.uint64)
    raw = np.random.Philox(key=key).random_raw(n) if n else np.zeros(0, np.uint64)
    return (np.asarray(raw, dtype=np.uint64) >> np.uint64(32)).astype(np.int64)


def link_schedule(network: Mapping[str, Any], src: int, dst: int, n_messages: int, rate_hz: float) -> LinkSchedule:
    """Every decision for link src→dst over ``n_messages`` messages, from the resolved ``network`` config."""
    n = int(n_messages)
    p = _per_message(link_conditions(network, src, dst), n, rate_hz)
    seed = int(network.get("seed", 0) or 0)
    init = draws(seed, src, dst, _INIT, 2)  # the kernel seeds each correlation state at random

    delay = p["delay_ms"].copy()
    if p["jitter_ms"].any():
        rnd = crandom(draws(seed, src, dst, _DELAY, n), p["jitter_correlation"], int(init[0]))
        delay = np.maximum(0.0, tabledist(p["delay_ms"], p["jitter_ms"], rnd, p["dist"]))

    ge = p["ge"]
    lost1 = np.zeros(n, dtype=bool)
    loss_thr = np.zeros(n, dtype=np.int64)  # a second copy's loss probability, u32 units
    if (p["loss"] > 0).any():
        lost1 = random_loss(draws(seed, src, dst, _LOSS, n), p["loss"], p["loss_correlation"], int(init[1]))
        loss_thr = percent_to_u32(p["loss"])
    if ge.any():
        ge_lost, bad = gilbert_elliott_loss(
            draws(seed, src, dst, _GE_TRANSITION, n),
            draws(seed, src, dst, _GE_LOSS, n),
            p["ge_p"],
            p["ge_r"],
            p["ge_1h"],
            p["ge_1k"],
        )
        lost1 = np.where(ge, ge_lost, lost1)
        loss_thr = np.where(ge, percent_to_u32(np.where(bad, p["ge_1h"], p["ge_1k"])), loss_thr)

    dup_thr = percent_to_u32(p["duplicate"])
    duplicated = np.zeros(n, dtype=bool)
    lost = lost1
    if dup_thr.any():
        dup = (dup_thr > 0) & (dup_thr >= draws(seed, src, dst, _DUPLICATE, n))
        lost2 = below(draws(seed, src, dst, _DUP_LOSS, n), loss_thr)
        copy2 = dup & ~lost1 & ~lost2  # the clone passes the shim again
        delay2 = delay
        if p["jitter_ms"].any():
            delay2 = np.maximum(
                0.0, tabledist(p["delay_ms"], p["jitter_ms"], draws(seed, src, dst, _DUP_DELAY, n), p["dist"])
            )
        delay = np.where(copy2 & (delay2 < delay), delay2, delay)
        duplicated = copy2

    usable = np.arange(n, dtype=np.int64) + delay_steps(delay, rate_hz)
    usable[lost] = NEVER
    return LinkSchedule(src, dst, delay, lost, duplicated, usable)


def used_steps(schedule: LinkSchedule, n_steps: int) -> np.ndarray:
    """For each update k = 0 … n_steps, the newest message m with usable_step[m] <= k; -1 if none.

    Shape (n_steps + 1,), int64. Row 0 is the initial state (no update), always -1.
    This is what the receiver holds when it runs update k: "newest usable by step".
    """
    newest = np.full(n_steps + 1, -1, dtype=np.int64)
    ok = schedule.usable_step <= n_steps
    np.maximum.at(newest, schedule.usable_step[ok], np.nonzero(ok)[0])
    return np.maximum.accumulate(newest)
