"""``driver: fake``: a simulated one-axis device behind the driver interface, for tests and benches.

A mass on a damper (``mass_kg``, ``damping``), pushed by a constant hand force (``hand_force_n``)
and by whatever force was written last, stepped by explicit Euler at every :meth:`read`:
``dt_s`` (default one tick of the run) per read, so that a run with it is deterministic, or the
host's monotonic time since the previous read with ``wall_clock: true``. It records every
written force with its time (:attr:`FakeDevice.writes`), which the safety tests read, and it
can report a nominal maximum force (``max_force_n``) as a real SDK would.
"""

from __future__ import annotations

import time
from typing import Any

from haptic_coop.peer.device.driver import Context, Reading, given_options

__all__ = ["FakeDevice"]

_OPTIONS = {"mass_kg", "damping", "hand_force_n", "x0_m", "dt_s", "wall_clock", "max_force_n"}


class FakeDevice:
    """See the module docstring; ``options`` are the config's ``users[i].device.options``."""

    def __init__(self, options: dict[str, Any] | None = None, context: Context | None = None):
        o = given_options(options, _OPTIONS, "fake")
        ctx = context or Context()
        self.mass_kg = float(o.get("mass_kg", 0.5))
        self.damping = float(o.get("damping", 5.0))
        self.hand_force_n = float(o.get("hand_force_n", 0.0))
        self.dt_s = float(o.get("dt_s", 1.0 / ctx.rate_hz))
        self.wall_clock = bool(o.get("wall_clock", False))
        self.max_force_n: float | None = None if o.get("max_force_n") is None else float(o["max_force_n"])
        self.x, self.v, self.force = float(o.get("x0_m", 0.0)), 0.0, 0.0
        self.sequence = 0
        self.opened = self.closed = False
        self.writes: list[tuple[float, float]] = []  # (time.monotonic(), force [N]) of every write
        self._last_read: float | None = None

    def open(self) -> None:
        self.opened = True

    def read(self) -> Reading:
        now = time.monotonic()
        dt = self.dt_s
        if self.wall_clock:
            dt = 0.0 if self._last_read is None else now - self._last_read
        self._last_read = now
        a = (self.hand_force_n + self.force - self.damping * self.v) / self.mass_kg
        self.x, self.v = self.x + dt * self.v, self.v + dt * a
        self.sequence += 1
        return Reading(self.x, self.v, self.force, time.monotonic_ns(), self.sequence)

    def write_force(self, force_n: float) -> None:
        self.force = float(force_n)
        self.writes.append((time.monotonic(), self.force))

    def close(self) -> None:
        self.closed = True
