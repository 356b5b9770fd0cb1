"""A haptic device, one axis: what a driver is, and the drivers by name.

A device driver is the only place device I/O happens: the model (peer.model) stays pure, and
the peer's loop reads the device, computes the coupler force and commands it in one and the
same tick (peer.process.loops). A driver is small: it opens the device, reads one axis, writes
a force it is given, and closes (:class:`Driver`; docs/devices.md has one in ~40 lines).
Everything that makes it safe is around it, the same for every driver
(peer.device.safety.SafeDevice): the force limit, the ramp when force output is armed, the
watchdog, the latched e-stop, and force zero first on every way out.

Drivers are found by name (:func:`create`), like coordination schemes: a built-in one
(:data:`BUILT_IN`), an installed one (an entry point in the group :data:`ENTRY_POINTS`:
``[project.entry-points."haptic_coop.devices"] bench = "lab.bench:Bench"``), or an import path
``package.module:ATTRIBUTE``; each is a callable taking the config's ``users[i].device``
options (a dict) and a :class:`Context`. ``model`` is not a driver: it is today's simulated
device (m_HD, b_HD), stepped by the model itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Protocol

from haptic_coop.peer import plugins
from haptic_coop.peer.model.params import DEVICE_MODEL

__all__ = [
    *("BUILT_IN", "ENTRY_POINTS", "MODEL", "REALTIME_ONLY", "Context", "DeviceError", "Driver", "Reading"),
    *("axis_of", "create", "factory", "given_options", "names", "one_line", "positive_time"),
]

MODEL = DEVICE_MODEL  # the simulated device of the model: no driver at all
ENTRY_POINTS = "haptic_coop.devices"
# built-in drivers: name -> "module:factory", imported only when configured (an SDK may be missing)
BUILT_IN = {
    "replay": "haptic_coop.peer.device.replay:ReplayDriver",
    "fake": "haptic_coop.peer.device.fake:FakeDevice",
    "touch": "haptic_coop.peer.device.openhaptics:TouchDriver",
    "forcedimension": "haptic_coop.peer.device.forcedimension:ForceDimensionDriver",
}


# a hand on the device: paced by the wall clock only (a lockstep wait would stall the servo loop)
REALTIME_ONLY = frozenset({"touch", "forcedimension"})


class DeviceError(RuntimeError):
    """A device that cannot be used (a missing SDK, no device, a bad option): one line, naming it."""


class Reading(NamedTuple):
    """One read of the device's axis."""

    position_m: float  # x [m]
    velocity_m_s: float  # ẋ [m/s]
    force_n: float  # the force actually applied [N]: the device's report, or the last one written
    time_ns: int  # when it was read: the device's monotonic clock, or this host's (time.monotonic_ns)
    sequence: int  # one more at every read


@dataclass(frozen=True)
class Context:
    """What a driver is told besides its options: the run's loop rate [Hz], the user index it serves,
    and the folder relative paths in its options are taken from."""

    rate_hz: float = 1000.0
    user: int = 0
    base_dir: str = "."


class Driver(Protocol):
    """A device's raw I/O. ``max_force_n``: its nominal maximum force [N] (None: unknown).

    ``write_force`` may be called from the loop and, to zero it, from the watchdog or a signal
    handler (SafeDevice serialises the calls); it writes what it is given, clamped already."""

    max_force_n: float | None

    def open(self) -> None: ...

    def read(self) -> Reading: ...

    def write_force(self, force_n: float) -> None: ...

    def close(self) -> None: ...


def given_options(options: dict[str, Any] | None, allowed: set[str], name: str) -> dict[str, Any]:
    """A driver's options that are set (the config's unset keys arrive as None); ValueError naming the
    first one ``name`` does not take."""
    given = {k: v for k, v in (options or {}).items() if v is not None}
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ValueError(f"options: unknown {unknown[0]!r} (driver {name!r} takes {sorted(allowed)})")
    return given


def axis_of(value: Any) -> int:
    """The config's ``axis`` (0, 1, 2 = x, y, z; None: 0), checked."""
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 2:
        raise ValueError(f"axis: must be 0, 1 or 2 (x, y, z), got {value!r}")
    return value


def positive_time(key: str, value: Any) -> float:
    """A driver option that is a time [s], finite and > 0; ValueError naming ``key``."""
    seconds = float(value)
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"{key}: must be a time > 0 s, got {seconds}")
    return seconds


def one_line(exc: BaseException) -> str:
    """An SDK's exception as one line of an error (its type, and its message's first line)."""
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def names() -> tuple[str, ...]:
    """The built-in and installed drivers' names (``model`` first)."""
    return (MODEL, *BUILT_IN, *sorted(plugins.entry_points(ENTRY_POINTS, built_in=BUILT_IN)))


def factory(name: str) -> Callable[..., Driver]:
    """The callable that makes driver ``name`` (DeviceError naming what is wrong)."""
    try:
        if name in BUILT_IN:
            return plugins.load_path(BUILT_IN[name])
        # an installed one of a built-in's name does not shadow it (as for schemes)
        made = plugins.find(name, plugins.entry_points(ENTRY_POINTS, built_in=BUILT_IN))
    except plugins.PluginError as exc:
        raise DeviceError(f"device.driver {name!r}: {exc.problem}") from None
    if made is None:
        listed = ", ".join(repr(n) for n in names())
        raise DeviceError(f"device.driver: must be one of {listed} (or a package.module:ATTRIBUTE), got {name!r}")
    return made


def create(name: str, options: dict[str, Any], context: Context) -> Driver:
    """Driver ``name`` made from its ``options`` (the config's ``users[i].device`` minus the keys of
    the safety layer and ``driver``); DeviceError (one line) if it cannot be."""
    make = factory(name)
    try:
        return make(options, context)
    except DeviceError:
        raise
    except (TypeError, ValueError, KeyError, OSError) as exc:
        raise DeviceError(f"device.driver {name!r}: {exc}") from None
