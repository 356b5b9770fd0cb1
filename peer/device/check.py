"""The first thing a lab runs at a new bench: read a device for a while, then push it gently.

:func:`check` reads a :class:`~haptic_coop.peer.device.safety.SafeDevice` at ``rate_hz`` for
``seconds`` (force zero), then arms it and commands a force ramp from 0 to ``force_n`` over
``ramp_s`` and back to 0, always within the device's limit, and reports what the device said:
where it was, how fast it moved, how often it could be read, and the force it reports applied
against the force commanded. Force is zero again when it returns, however it returns.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from haptic_coop.peer.device.safety import SafeDevice

__all__ = ["CheckResult", "check"]


@dataclass(frozen=True)
class CheckResult:
    """What :func:`check` saw. Positions [m], velocities [m/s], forces [N], rates [Hz]."""

    reads: int
    read_rate_hz: float  # reads over the span of their time stamps
    sequence_gaps: int  # reads whose sequence number did not follow the previous one's
    position_first_m: float
    position_min_m: float
    position_max_m: float
    velocity_max_abs_m_s: float
    force_limit_n: float
    force_commanded_max_n: float  # the largest force written (after the limit and the ramp)
    force_applied_max_n: float  # the largest the device reported applied
    moved_under_force_m: float  # position at the ramp's top minus before it

    def as_dict(self) -> dict:
        return asdict(self)


def _paced(device: SafeDevice, n: int, period_s: float, force=None) -> list:
    out, t = [], time.monotonic()
    for k in range(n):
        r = device.read()
        commanded = device.command(force(k)) if force is not None else None
        out.append((r, commanded))
        t += period_s
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return out


def check(device: SafeDevice, *, seconds: float = 2.0, force_n: float = 0.2, ramp_s: float = 1.0, rate_hz=1000.0):
    """See the module's docstring; ``device`` is opened and closed here. Returns a :class:`CheckResult`."""
    period = 1.0 / rate_hz
    with device:
        still = _paced(device, max(2, int(seconds * rate_hz)), period)
        device.arm()
        up = max(1, int(ramp_s * rate_hz))
        target = min(abs(force_n), device.limit_n) * (1 if force_n >= 0 else -1)
        pushed = _paced(device, 2 * up, period, force=lambda k: target * (k / up if k < up else 2 - k / up))
    reads = [r for r, _ in still + pushed]
    stamps = np.array([r.time_ns for r in reads], dtype=np.int64)
    seqs = np.array([r.sequence for r in reads])
    span_s = (stamps[-1] - stamps[0]) / 1e9
    x = np.array([r.position_m for r in reads])
    top = len(still) + up - 1
    return CheckResult(
        reads=len(reads),
        read_rate_hz=(len(reads) - 1) / span_s if span_s > 0 else float("inf"),
        sequence_gaps=int(np.sum(np.diff(seqs) != 1)),
        position_first_m=float(x[0]),
        position_min_m=float(x.min()),
        position_max_m=float(x.max()),
        velocity_max_abs_m_s=float(max(abs(r.velocity_m_s) for r in reads)),
        force_limit_n=device.limit_n,
        force_commanded_max_n=float(max(abs(c) for _, c in pushed)),
        force_applied_max_n=float(max(abs(r.force_n) for r, _ in pushed)),
        moved_under_force_m=float(x[top] - x[len(still) - 1]),
    )
