"""The netem-like shim: per directed link, the fate of every message as a pure function.

PRELIMINARY: constant delay only; jitter, loss, duplication and schedules come with issue 3
behind the same functions.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np


def delay_steps(delay_ms, rate_hz: float):
    """Steps until a message sent with one-way delay ``delay_ms`` is usable: max(1, round(Td/T)).

    Works elementwise on arrays. Rounding is numpy's (half to even), everywhere the same.
    """
    return np.maximum(1, np.rint(np.asarray(delay_ms, dtype=float) * rate_hz / 1000.0)).astype(np.int64)


@dataclass(frozen=True)
class LinkSchedule:
    """Fate of messages 0 … n-1 on link src→dst (message m carries the sender's state of step m).

    delay_ms:     (n,) float, the drawn one-way delay (jitter included) [ms]
    lost:         (n,) bool
    duplicated:   (n,) bool
    usable_step:  (n,) int64, first update that may use message m: m + max(1, round(d/T));
                  for a lost message, a value past every step (never usable).
    """

    src: int
    dst: int
    delay_ms: np.ndarray
    lost: np.ndarray
    duplicated: np.ndarray
    usable_step: np.ndarray


NEVER = np.iinfo(np.int64).max


def link_schedule(network: Mapping[str, Any], src: int, dst: int, n_messages: int, rate_hz: float) -> LinkSchedule:
    """Every decision for link src→dst over ``n_messages`` messages, from the resolved ``network`` config."""
    delay = np.full(n_messages, float(network["delay_ms"]))
    usable = np.arange(n_messages, dtype=np.int64) + delay_steps(delay, rate_hz)
    return LinkSchedule(src, dst, delay, np.zeros(n_messages, bool), np.zeros(n_messages, bool), usable)


def used_steps(schedule: LinkSchedule, n_steps: int) -> np.ndarray:
    """For each update k = 0 … n_steps, the newest message m with usable_step[m] <= k; -1 if none.

    Shape (n_steps + 1,), int64. Row 0 is the initial state (no update), always -1.
    This is what the receiver holds when it runs update k: "newest usable by step".
    """
    newest = np.full(n_steps + 1, -1, dtype=np.int64)
    ok = schedule.usable_step <= n_steps
    np.maximum.at(newest, schedule.usable_step[ok], np.nonzero(ok)[0])
    return np.maximum.accumulate(newest)
