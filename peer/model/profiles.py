"""What drives each user's device over time: a force profile F_h(t), or a hand's target x_t(t).

A profile is a pure scalar function of the update index, built once from a user's resolved
config entry. The time of an update is defined here, once, for the peer, the reference and
every closed-form test:

    update k (the one producing state k from state k−1, k ≥ 1) starts at t_k = (k − 1) / rate_hz

and the profile is sampled there: explicit Euler advances state k−1 with the inputs at
its own time, so ``value(k) = f(t_k)`` (the issue's "F_h at step k = f(k·T)" counts from the
state the update starts from). ``(k − 1) / rate_hz`` (a division, not a product with
T = 1/rate_hz) gives exactly the decimal times a config writes (0.5 s at 1 kHz is update 501).

Kinds (``users[i].force.kind`` or ``users[i].hand.target.kind``) and their fields, with the
force's ``_n`` (N) names; a hand target has the same fields with ``_m`` (m) names
(:data:`FORCE`, :data:`TARGET`):

* ``constant`` {force_n}
* ``step`` {at_s, before_n, after_n}: before_n while t < at_s, after_n from at_s on
* ``ramp`` {start_s, end_s, from_n, to_n}: from_n until start_s, linear to to_n at end_s, held
* ``sine`` {offset_n, amplitude_n, frequency_hz, phase_deg}: offset + amplitude·sin(2π f t + φ)
* ``chirp`` {offset_n, amplitude_n, f0_hz, f1_hz, duration_s}: a linear sweep from f0 to f1
  over duration_s, phase 2π (f0 t + (f1 − f0) t² / (2 duration_s)); after it the phase goes
  on at f1 (continuous)
* ``table`` {t_s, force_n}: piecewise linear through the points, the first value held
  before the first time, the last one after the last time
* ``csv`` {path, time_column, force_column}: a recorded force; the config loader reads the
  file and carries its samples in the resolved config as ``t_s`` and ``force_n``, so a peer
  on another host needs no file; it is then a table (linear between samples: resampled at
  the loop rate by evaluation at each update's time)

Evaluation is O(1) per update and nothing is allocated per run in proportion to its
duration: a table keeps a moving segment index (a call earlier than the last one searches
again, so the value never depends on the call order). Only ``math`` floats: a peer and the
reference get every value from this same code, bit for bit.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import Any, Mapping, NamedTuple, Sequence

KINDS = ("constant", "step", "ramp", "sine", "chirp", "table", "csv")


class Quantity(NamedTuple):
    """How a profile's value fields are named: a force [N] (``_n``) or a hand target [m] (``_m``)."""

    suffix: str  # the unit suffix of before/after/from/to/offset/amplitude
    level: str  # the constant's value, and a table's (and a loaded csv's) value list
    column: str  # a csv's value column key


FORCE = Quantity("_n", "force_n", "force_column")
TARGET = Quantity("_m", "position_m", "position_column")


def update_time(k: int, rate_hz: float) -> float:
    """t_k = (k − 1) / rate_hz [s]: the start of update k, where its inputs are sampled."""
    return (k - 1) / rate_hz


def first_update_at(t_s: float, rate_hz: float) -> int:
    """The first update k ≥ 1 whose time t_k is ≥ ``t_s`` (exactly, by :func:`update_time`)."""
    k = max(1, int(math.floor(t_s * rate_hz)) + 1)
    while k > 1 and update_time(k - 1, rate_hz) >= t_s:
        k -= 1
    while update_time(k, rate_hz) < t_s:
        k += 1
    return k


class Profile:
    """A value per update: ``value(k)`` [N or m] for k ≥ 1.

    ``settles_at``: the first update from which the value never changes again (None: it
    varies to the end, a sine or a chirp); used to find the quiet tail of a run whose
    stability is judged from its trace.
    """

    settles_at: int | None = 1

    def __init__(self, rate_hz: float):
        self.rate_hz = float(rate_hz)

    def value(self, k: int) -> float:
        raise NotImplementedError


class Constant(Profile):
    def __init__(self, rate_hz: float, level: float):
        super().__init__(rate_hz)
        self.level = float(level)

    def value(self, k: int) -> float:
        return self.level


class Step(Profile):
    def __init__(self, rate_hz: float, at_s: float, before: float, after: float):
        super().__init__(rate_hz)
        self.at_s, self.before, self.after = float(at_s), float(before), float(after)
        self.settles_at = first_update_at(self.at_s, self.rate_hz)

    def value(self, k: int) -> float:
        return self.before if (k - 1) / self.rate_hz < self.at_s else self.after


class Ramp(Profile):
    def __init__(self, rate_hz: float, start_s: float, end_s: float, start: float, end: float):
        super().__init__(rate_hz)
        self.start_s, self.end_s, self.start, self.end = float(start_s), float(end_s), float(start), float(end)
        self.slope = (self.end - self.start) / (self.end_s - self.start_s)
        self.settles_at = first_update_at(self.end_s, self.rate_hz)

    def value(self, k: int) -> float:
        t = (k - 1) / self.rate_hz
        if t <= self.start_s:
            return self.start
        if t >= self.end_s:
            return self.end
        return self.start + self.slope * (t - self.start_s)


class Sine(Profile):
    def __init__(self, rate_hz: float, offset: float, amplitude: float, frequency_hz: float, phase_deg: float):
        super().__init__(rate_hz)
        self.offset, self.amplitude = float(offset), float(amplitude)
        self.omega = 2.0 * math.pi * float(frequency_hz)  # ω [rad/s]
        self.phase = math.radians(float(phase_deg))  # φ [rad]
        self.settles_at = 1 if self.amplitude == 0.0 else None

    def value(self, k: int) -> float:
        return self.offset + self.amplitude * math.sin(self.omega * ((k - 1) / self.rate_hz) + self.phase)


class Chirp(Profile):
    def __init__(self, rate_hz: float, offset: float, amplitude: float, f0_hz: float, f1_hz: float, duration_s: float):
        super().__init__(rate_hz)
        self.offset, self.amplitude = float(offset), float(amplitude)
        self.f0, self.f1, self.duration = float(f0_hz), float(f1_hz), float(duration_s)
        self.sweep = (self.f1 - self.f0) / (2.0 * self.duration)  # (f1 − f0) / (2 D) [1/s²]
        self.end_phase = 2.0 * math.pi * (self.f0 * self.duration + self.sweep * self.duration * self.duration)
        self.settles_at = 1 if self.amplitude == 0.0 else None

    def value(self, k: int) -> float:
        t = (k - 1) / self.rate_hz
        if t <= self.duration:
            phase = 2.0 * math.pi * (self.f0 * t + self.sweep * t * t)
        else:
            phase = self.end_phase + 2.0 * math.pi * self.f1 * (t - self.duration)
        return self.offset + self.amplitude * math.sin(phase)


class Table(Profile):
    """Piecewise linear through (t_s[i], values[i]), t_s strictly increasing; held outside."""

    def __init__(self, rate_hz: float, t_s: Sequence[float], values: Sequence[float]):
        super().__init__(rate_hz)
        self.t = [float(x) for x in t_s]
        self.v = [float(x) for x in values]
        if not self.t or len(self.t) != len(self.v):
            raise ValueError("a table needs as many values as times, at least one")
        # slope of segment i (from point i to i+1), computed once: every caller uses these.
        self.slope = [(self.v[i + 1] - self.v[i]) / (self.t[i + 1] - self.t[i]) for i in range(len(self.t) - 1)]
        self.last = len(self.t) - 1
        self.segment = 0  # the segment of the last call: the next one is usually the same or the next
        self.settles_at = first_update_at(self.t[-1], self.rate_hz)

    def value(self, k: int) -> float:
        t = (k - 1) / self.rate_hz
        ts = self.t
        if t <= ts[0]:
            return self.v[0]
        if t >= ts[self.last]:
            return self.v[self.last]
        i = self.segment
        if t < ts[i]:  # earlier than the last call: search again
            i = bisect_right(ts, t) - 1
        while ts[i + 1] <= t:
            i += 1
        self.segment = i
        return self.v[i] + self.slope[i] * (t - ts[i])


def profile(spec: Mapping[str, Any], quantity: Quantity, rate_hz: float) -> Profile:
    """The profile of one resolved ``force`` (quantity :data:`FORCE`) or ``hand.target`` (:data:`TARGET`) entry."""
    kind = spec["kind"]
    u = quantity.suffix
    if kind == "constant":
        return Constant(rate_hz, spec[quantity.level])
    if kind == "step":
        return Step(rate_hz, spec["at_s"], spec[f"before{u}"], spec[f"after{u}"])
    if kind == "ramp":
        return Ramp(rate_hz, spec["start_s"], spec["end_s"], spec[f"from{u}"], spec[f"to{u}"])
    if kind == "sine":
        return Sine(rate_hz, spec[f"offset{u}"], spec[f"amplitude{u}"], spec["frequency_hz"], spec["phase_deg"])
    if kind == "chirp":
        return Chirp(
            rate_hz, spec[f"offset{u}"], spec[f"amplitude{u}"], spec["f0_hz"], spec["f1_hz"], spec["duration_s"]
        )
    if kind in ("table", "csv"):  # a csv's samples were loaded into the resolved config
        return Table(rate_hz, spec["t_s"], spec[quantity.level])
    raise ValueError(f"profile kind must be one of {KINDS}, got {kind!r}")


def drive(user: Mapping[str, Any], rate_hz: float) -> tuple[Profile, bool]:
    """(profile, is_hand) of one resolved user: its force F_h(t) [N], or its hand's target x_t(t) [m].

    ``force_n`` is a constant force; ``force`` a force profile; ``hand`` a spring-damper hand
    whose ``target`` profile is returned (the hand law itself is in peer.model.dynamics.step).
    """
    if user.get("hand") is not None:
        return profile(user["hand"]["target"], TARGET, rate_hz), True
    if user.get("force") is not None:
        return profile(user["force"], FORCE, rate_hz), False
    return Constant(rate_hz, user["force_n"]), False
