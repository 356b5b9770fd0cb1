"""What makes any device driver safe to put a hand on: the same rules for every driver.

:class:`SafeDevice` wraps a :class:`~haptic_coop.peer.device.driver.Driver`:

* **a force limit**: every command is clamped to ±``force_limit_n`` (config
  ``users[i].device.force_limit_n``), never above the device's own nominal maximum where the
  driver reports one (``max_force_n``);
* **a ramp on arm**: from the first command after :meth:`SafeDevice.arm` the commanded force
  is scaled from 0 to 1 over ``ramp_s`` seconds, so nothing jumps into the hand when output starts;
* **a watchdog**: a thread of its own that writes force zero when :meth:`SafeDevice.command`
  has not been called for ``watchdog_s`` since the last call (a stalled loop, a paused process,
  a GIL held elsewhere); force then comes back through the ramp once commands resume, never as
  the stale force of before the stall (``watchdog_trips`` counts them). The count starts at the
  first command after arming (a run arms before its first tick, which may be some way off);
* **an e-stop**: :meth:`SafeDevice.estop` writes force zero at once and latches: every later
  command writes zero until :meth:`SafeDevice.arm` is called again;
* **force zero first** on every way out: :meth:`SafeDevice.close` (the run's end, an exception,
  SIGINT or SIGTERM, a lost orchestrator: the peer's shutdown calls it before anything else)
  writes zero before it closes the driver, and a close that fails still zeroed first.

Times are the host's monotonic clock (``clock``; tests pass their own). Every write goes
through one lock, so the loop, the watchdog and a signal handler never interleave writes.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any, Callable

from haptic_coop.peer.device.driver import Context, DeviceError, Driver, Reading, create

__all__ = ["DEFAULT_FORCE_LIMIT_N", "DEFAULT_RAMP_S", "DEFAULT_WATCHDOG_S", "SafeDevice", "from_config"]

DEFAULT_FORCE_LIMIT_N = 3.0  # a desktop device's continuous force (the Touch: 0.88 N; a Falcon: ~9 N peak)
DEFAULT_RAMP_S = 1.0
DEFAULT_WATCHDOG_S = 0.05  # 50 ticks at 1 kHz: a shared host's scheduler stalls a loop for 10 ms now and then


class SafeDevice:
    """``driver`` with the safety rules of the module's docstring (a context manager: opened, then
    closed with force zero first). ``tripped``: why force output is latched off (None: it is not)."""

    def __init__(
        self,
        driver: Driver,
        *,
        force_limit_n: float = DEFAULT_FORCE_LIMIT_N,
        ramp_s: float = DEFAULT_RAMP_S,
        watchdog_s: float = DEFAULT_WATCHDOG_S,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not (math.isfinite(force_limit_n) and force_limit_n >= 0):
            raise DeviceError(f"device.force_limit_n: must be a finite force >= 0 N, got {force_limit_n}")
        if not (ramp_s >= 0 and watchdog_s > 0):
            raise DeviceError(f"device: ramp_s must be >= 0 and watchdog_s > 0, got {ramp_s}, {watchdog_s}")
        nominal = getattr(driver, "max_force_n", None)
        self.driver = driver
        self.limit_n = min(force_limit_n, nominal) if nominal is not None else force_limit_n
        self.ramp_s, self.watchdog_s, self.clock = ramp_s, watchdog_s, clock
        self.armed_at: float | None = None
        self.tripped: str | None = "not armed"
        self.last_command_at: float | None = None  # None: no command since arming (the watchdog waits)
        self.last_written = 0.0
        self.watchdog_trips = 0
        self._stalled = False  # the watchdog zeroed the force: the next command re-arms through the ramp
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        self._open = False

    # ------------------------------------------------------------ life cycle

    def open(self) -> SafeDevice:
        self.driver.open()
        nominal = getattr(self.driver, "max_force_n", None)  # a driver may learn it only once open
        if nominal is not None:
            self.limit_n = min(self.limit_n, nominal)
        self._open = True
        self._write(0.0)
        self._watchdog = threading.Thread(target=self._watch, name="device-watchdog", daemon=True)
        self._watchdog.start()
        return self

    def __enter__(self) -> SafeDevice:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def arm(self) -> None:
        """Force output on, through the ramp; clears a latched e-stop or watchdog trip."""
        with self._lock:
            self.armed_at = self.clock()
            self.last_command_at = None
            self.tripped = None
            self._stalled = False

    def estop(self, why: str = "e-stop") -> None:
        """Force zero now, latched until :meth:`arm`. Safe from any thread and from a signal handler."""
        self.tripped = why
        self._write(0.0)

    def close(self) -> None:
        """Force zero, then close the driver (idempotent)."""
        if not self._open:
            return
        self._stop.set()
        try:
            self.estop("closed")
        finally:
            self._open = False
            if self._watchdog is not None:
                self._watchdog.join(timeout=1.0)
            self.driver.close()

    # ------------------------------------------------------------ the loop's side

    def read(self) -> Reading:
        return self.driver.read()

    def command(self, force_n: float) -> float:
        """Write ``force_n`` [N], clamped to the limit and scaled by the ramp (zero while tripped);
        kicks the watchdog. Returns the force written."""
        now = self.clock()
        with self._lock:
            if self._stalled or (self.tripped is None and self.last_command_at is None):
                # the first command since arming, or back from a stall: the ramp starts now
                self.armed_at, self._stalled = now, False
            self.last_command_at = now
            if self.tripped is not None or self.armed_at is None:
                force = 0.0
            else:
                f = force_n if math.isfinite(force_n) else 0.0
                force = max(-self.limit_n, min(self.limit_n, f)) * self.ramp(now)
            self._write_locked(force)
        return force

    def ramp(self, now: float) -> float:
        """The ramp's factor at ``now``: 0 … 1 over ``ramp_s`` from the arming."""
        if self.armed_at is None:
            return 0.0
        if self.ramp_s == 0:
            return 1.0
        return min(1.0, max(0.0, (now - self.armed_at) / self.ramp_s))

    # ------------------------------------------------------------ internals

    def _write(self, force: float) -> None:
        with self._lock:
            self._write_locked(force)

    def _write_locked(self, force: float) -> None:
        if self._open:
            self.driver.write_force(force)
            self.last_written = force

    def _watch(self) -> None:
        period = self.watchdog_s / 4
        while not self._stop.wait(period):
            with self._lock:
                last = self.last_command_at
                if self.tripped is None and not self._stalled and last is not None:
                    if self.clock() - last > self.watchdog_s:
                        self._write_locked(0.0)
                        self._stalled = True
                        self.watchdog_trips += 1


# the config's users[i].device keys of this layer (SafeDevice's arguments), and those its driver takes
SAFETY_KEYS = ("force_limit_n", "ramp_s", "watchdog_s")
DRIVER_OPTION_KEYS = ("source", "source_user", "axis")  # beside ``options``: a lab's driver's own


def from_config(device: dict, *, rate_hz: float, user: int, base_dir: str = ".") -> SafeDevice:
    """The device of a resolved ``users[i].device`` section (a driver other than ``model``), made
    safe and not yet opened. DeviceError (one line) if it cannot be made."""
    given = {k: v for k, v in device.items() if v is not None}
    options = {k: given[k] for k in DRIVER_OPTION_KEYS if k in given} | dict(given.get("options") or {})
    driver = create(device["driver"], options, Context(rate_hz=rate_hz, user=user, base_dir=base_dir))
    safety: dict[str, Any] = {k: float(given[k]) for k in SAFETY_KEYS if k in given}
    return SafeDevice(driver, **safety)
