"""The peer's clocks.

``RealtimeClock``: update k is due at ``start_ns + k·period_ns`` on the monotonic clock
(absolute deadlines: a late tick never shifts the later ones, so there is no drift). It
sleeps until ~``spin_ns`` before the deadline and spins the rest (releasing the GIL, so
Zenoh's threads can deliver meanwhile), then says how late the work started.
A tick that starts more than one period late is a deadline miss.

Lockstep has no clock: virtual time advances as soon as the inbox has every usable message.

Time base (``now_ns``): network.wire.timebase, shared with the orchestrator.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time

from haptic_coop.network.wire.timebase import now_ns


def tune_for_realtime(rt_priority: int | None = None) -> str:
    """Best-effort: 1 ns timer slack (precise sleeps), short GIL switch interval, and, if
    ``rt_priority`` (or $HAPTIC_RT_PRIORITY) is set and allowed, SCHED_FIFO for the loop thread.
    Returns the scheduling policy in effect ("fifo:<prio>" or "other").

    Default priority: $HAPTIC_RT_PRIORITY, else 10; 0 keeps the normal scheduler. The
    loop sleeps most of every period and spins at most ``spin_ns``, so a FIFO loop leaves
    the CPU to everyone else ~85 % of the time; unprivileged users silently get "other".
    """
    sys.setswitchinterval(0.0002)
    policy = "other"
    if rt_priority is None:
        rt_priority = int(os.environ.get("HAPTIC_RT_PRIORITY", "10") or 0)
    if rt_priority and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            policy = f"fifo:{rt_priority}"
        except (OSError, PermissionError):
            pass
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK = 29
        except (OSError, AttributeError):
            pass
    return policy


# Sleep until this long before a deadline, then spin (releasing the GIL). Measured here with
# 1 ns timer slack: a 0.8 ms sleep overshoots by 39 µs at p50, 46 µs at p90; so a 60 µs spin
# usually spins ~20 µs, where 150 µs cost ~0.1 core per peer at 1 kHz for nothing.
SPIN_NS = 60_000


class RealtimeClock:
    """Absolute-deadline ticker for updates 1 … n_steps: how late each tick started (``late_ns`` of
    the last), how many missed their period (``misses``). No per-step storage (the recorder keeps it)."""

    def __init__(self, start_ns: int, period_ns: int, spin_ns: int = SPIN_NS):
        self.start_ns = int(start_ns)
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
        self.late_ns = 0
        self.misses = 0

    def wait(self, k: int) -> int:
        """Block until update k is due; returns the time work starts (now_ns, never before the
        deadline ``start_ns + k·period_ns``); ``late_ns`` is how late that is."""
        deadline = self.start_ns + k * self.period_ns
        remaining = deadline - now_ns()
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
        now = now_ns()
        while now < deadline:
            time.sleep(0)  # releases the GIL for Zenoh's threads
            now = now_ns()
        late = self.late_ns = now - deadline
        if late > self.period_ns and k > 0:  # tick 0 starts the run, it is no update (misses ≤ updates)
            self.misses += 1
        return now
