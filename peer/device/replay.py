"""``driver: replay``: a recorded device trajectory played back through the driver interface.

One hand, recorded once, then drives every scheme and every network condition. ``source`` is a
run folder (its trace.npz and summary.json), a run's trace.npz (its summary.json beside it), or
a CSV of ``t, x[, v]`` (s, m, m/s; a header line is skipped; without v, v is the gradient of x);
``source_user`` is which user of that run (default: the replaying user's own index).

What update k of the replaying run reads is what the recorded device was when that run's
update k began:

* a run whose user had the model's device: its row k is the state after update k, which update
  k + 1 started from: update k reads row k − 1;
* a run whose user had a driver: its row k is what update k read: update k reads row k;
* a CSV: its samples at the tick's time k / rate_hz (linear interpolation; held after its end).

So a lockstep run replaying its own user 0's recorded device (the rest of the config the same)
reproduces that run's copies to the bit (tests/test_devices.py).

Physically, replaying positions makes the hand infinitely stiff: it moves as recorded whatever
the coupler pushes, and the coupler forces in the trace are what that hand would have felt. The
force written is reported as applied (nothing resists it). docs/devices.md has the alternative.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from haptic_coop.peer.device.driver import Context, Reading
from haptic_coop.peer.model.params import DEVICE_MODEL, device_driver

__all__ = ["ReplayDriver", "recorded_readings"]


def recorded_readings(source: str | Path, user: int, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, v) arrays: element k is what update k reads (element 0: the recording's start), from
    ``source`` (see the module's docstring). ValueError (one line) if it cannot be read."""
    path = Path(source)
    if path.is_dir():
        path = path / "trace.npz"
    if path.suffix == ".csv":
        return _from_csv(path, rate_hz)
    summary = path.parent / "summary.json"
    try:
        with np.load(path) as data:
            x, v = np.asarray(data["x_device"], float), np.asarray(data["v_device"], float)
        users = json.loads(summary.read_text())["config"]["users"]
    except FileNotFoundError as exc:
        raise ValueError(f"source: {exc.filename} not found (a run folder, its trace.npz, or a CSV)") from None
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"source: {path} is not a run's trace and summary ({exc})") from None
    if not 0 <= user < x.shape[1]:
        raise ValueError(f"source_user: {path} has users 0 … {x.shape[1] - 1}, got {user}")
    x, v = x[:, user], v[:, user]
    if device_driver(users[user]) == DEVICE_MODEL:  # row k is after update k: update k read row k - 1
        x, v = np.concatenate([x[:1], x[:-1]]), np.concatenate([v[:1], v[:-1]])
    return x, v


def _from_csv(path: Path, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except OSError as exc:
        raise ValueError(f"source: cannot read {path} ({exc.strerror})") from None
    try:
        float(rows[0][0])
    except (ValueError, IndexError):
        rows = rows[1:]  # a header line
    try:
        table = np.array([[float(c) for c in r[:3]] for r in rows])
    except ValueError as exc:
        raise ValueError(f"source: {path}: not numbers ({exc})") from None
    if table.ndim != 2 or table.shape[0] < 2 or table.shape[1] < 2 or np.any(np.diff(table[:, 0]) <= 0):
        raise ValueError(f"source: {path}: needs two or more rows of t, x[, v] with t increasing")
    t, x = table[:, 0], table[:, 1]
    v = table[:, 2] if table.shape[1] > 2 else np.gradient(x, t)
    ticks = np.arange(int(np.ceil(t[-1] * rate_hz)) + 1) / rate_hz
    return np.interp(ticks, t, x), np.interp(ticks, t, v)


class ReplayDriver:
    """See the module's docstring; ``options``: ``source`` and ``source_user`` (the config's keys)."""

    max_force_n: float | None = None

    def __init__(self, options: dict[str, Any], context: Context | None = None):
        ctx = context or Context()
        source = Path(str(options["source"]))
        if not source.is_absolute():
            source = Path(ctx.base_dir) / source
        user = options.get("source_user")
        self.x, self.v = recorded_readings(source, ctx.user if user is None else int(user), ctx.rate_hz)
        self.sequence = 0
        self.force = 0.0

    def open(self) -> None:
        pass

    def read(self) -> Reading:
        self.sequence += 1
        k = min(self.sequence, len(self.x) - 1)  # the k-th read is update k's; held after the end
        return Reading(float(self.x[k]), float(self.v[k]), self.force, time.monotonic_ns(), self.sequence)

    def write_force(self, force_n: float) -> None:
        self.force = float(force_n)

    def close(self) -> None:
        pass
