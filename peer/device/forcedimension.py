"""``driver: forcedimension``: a Force Dimension device (omega, delta, sigma, lambda) or a Novint
Falcon, through the DHD API of the Force Dimension SDK (the forcedimension-core package's
``forcedimension_core.dhd``).

DHD is called from the peer's loop itself, one axis (``axis``: 0, 1 or 2 for x, y, z):
:meth:`ForceDimensionDriver.read` reads the position [m] (dhd.getPosition) and the SDK's velocity
estimate [m/s] (dhd.getLinearVelocity, a moving window over the controller's positions); where
the SDK has no estimate yet (it needs two positions within its window, so the first reads may
have none) the velocity is the finite difference of this driver's last two positions over the
host's monotonic time. :meth:`ForceDimensionDriver.write_force` sets the force [N] on the axis
and zero on the other two (dhd.setForce; DHD adds its gravity compensation on top, as it does for
every force command). The force a reading reports is the last one written.

The device's own watchdog (controller firmware >= 3.0: it disables forces and engages the brakes
when no force command arrives for a while) is set to ``watchdog_s`` (default 0.01 s; SafeDevice's own is
longer) with dhd.expert.setWatchdog, in units of 125 µs (1 … 255: at most 31.875 ms); it covers
what SafeDevice's watchdog thread cannot: a host process that died or froze. Where setWatchdog
needs DHD's expert mode it is enabled for that one call only. A device without the feature:
``sdk_watchdog: false`` (SafeDevice's watchdog alone); otherwise ``open()`` fails, naming it.

``open()``: dhd.open (dhd.openID with ``device_index``), force zero (dhd.setForce), the watchdog,
then force output on (dhd.enableForce). ``close()``: force zero, force output off, dhd.close, each
tried even if one before it failed. ``max_force_n`` is None: DHD reports no nominal maximum
(dhd.getMaxForce is a software limit set with dhd.setMaxForce, -1 when none is set). Every DHD
call returns -1 on failure; the DeviceError then carries dhd.errorGetLastStr().
"""

from __future__ import annotations

import importlib
import math
import time
from typing import Any, Callable

from haptic_coop.peer.device.driver import (
    Context,
    DeviceError,
    Reading,
    axis_of,
    given_options,
    one_line,
    positive_time,
)

__all__ = ["ForceDimensionDriver"]

NAME = "forcedimension"
WATCHDOG_UNIT_S = 125e-6  # DHD's watchdog counts 125 µs
WATCHDOG_MAX_UNITS = 255  # in one unsigned byte
DEFAULT_WATCHDOG_S = 0.01
_OPTIONS = {"axis", "watchdog_s", "sdk_watchdog", "device_index"}
_MISSING = (
    f"device.driver {NAME!r}: the forcedimension-core package is not installed "
    "(pip install 'haptic-coop[forcedimension]'); it needs the Force Dimension SDK and a Force Dimension "
    "or Novint Falcon device"
)


def _sdk() -> tuple[Any, Any, Any]:
    """forcedimension-core's dhd, dhd.expert and constants modules, or DeviceError (one line)."""
    try:
        importlib.import_module("forcedimension_core")  # first: a missing package is then named as such
        return tuple(  # type: ignore[return-value]
            importlib.import_module(f"forcedimension_core.{m}") for m in ("dhd", "dhd.expert", "constants")
        )
    except ModuleNotFoundError as exc:
        if exc.name in ("forcedimension_core", None):
            raise DeviceError(_MISSING) from None
        raise DeviceError(f"device.driver {NAME!r}: forcedimension_core cannot be imported ({one_line(exc)})") from None
    except ImportError as exc:  # forcedimension_core.runtime raises it when it cannot load libdrd
        raise DeviceError(
            f"device.driver {NAME!r}: the Force Dimension SDK library (libdrd) cannot be loaded "
            f"({one_line(exc)}); install the SDK and set FDSDK to its folder"
        ) from None


def watchdog_units(watchdog_s: float) -> int:
    """``watchdog_s`` [s] in DHD's watchdog units (125 µs, rounded up so it is never shorter);
    ValueError outside 1 … 255 units."""
    seconds = positive_time("watchdog_s", watchdog_s)
    units = math.ceil(seconds / WATCHDOG_UNIT_S - 1e-9)  # the tolerance: 0.01 s is 80 units, not 81
    if units > WATCHDOG_MAX_UNITS:
        raise ValueError(
            f"watchdog_s: DHD's watchdog is at most {WATCHDOG_MAX_UNITS * WATCHDOG_UNIT_S:g} s "
            f"({WATCHDOG_MAX_UNITS} × 125 µs), got {watchdog_s}"
        )
    return units


class ForceDimensionDriver:
    """See the module's docstring. ``options``: ``axis`` (0), ``watchdog_s`` (0.01 s),
    ``sdk_watchdog`` (true), ``device_index`` (none: the first device DHD finds)."""

    max_force_n: float | None = None

    def __init__(
        self,
        options: dict[str, Any] | None = None,
        context: Context | None = None,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ):
        o = given_options(options, _OPTIONS, NAME)
        self.axis = axis_of(o.get("axis"))
        self.watchdog_s = float(o.get("watchdog_s", DEFAULT_WATCHDOG_S))
        self.watchdog_units = watchdog_units(self.watchdog_s)
        self.sdk_watchdog = o.get("sdk_watchdog", True)
        if not isinstance(self.sdk_watchdog, bool):
            raise ValueError(f"sdk_watchdog: must be true or false, got {self.sdk_watchdog!r}")
        index = o.get("device_index")
        if index is not None and (isinstance(index, bool) or not isinstance(index, int) or index < 0):
            raise ValueError(f"device_index: must be an index >= 0, got {index!r}")
        self.device_index: int | None = index
        self.clock_ns = clock_ns
        self.id: int | None = None  # DHD's device ID while open
        self.force = 0.0
        self.sequence = 0
        self._last: tuple[float, int] | None = None  # (position [m], time [ns]) of the previous read
        self._dhd, self._expert, self._constants = _sdk()

    # ------------------------------------------------------------ life cycle

    def open(self) -> None:
        """Open the device, force zero, set its watchdog, then force output on (DeviceError, the
        device closed again, if any of it fails)."""
        dhd = self._dhd
        device = dhd.open() if self.device_index is None else dhd.openID(self.device_index)
        if device < 0:
            which = "a device" if self.device_index is None else f"device {self.device_index}"
            raise DeviceError(f"device.driver {NAME!r}: DHD cannot open {which} ({dhd.errorGetLastStr()})")
        self.id = device
        try:
            self.write_force(0.0)
            if self.sdk_watchdog:
                self._set_watchdog()
            self._check(dhd.enableForce(True, device), "dhd.enableForce(True)")
        except DeviceError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 — a ctypes SDK fails in many ways (ArgumentError, …): one line
            self.close()
            raise DeviceError(f"device.driver {NAME!r}: DHD failed to start the device ({one_line(exc)})") from None
        except BaseException:
            self.close()
            raise

    def _set_watchdog(self) -> None:
        expert, units = self._expert, self.watchdog_units
        if expert.setWatchdog(units, self.id) >= 0:
            return
        if int(self._dhd.errorGetLast()) == int(self._constants.ErrorNum.EXPERT_MODE_DISABLED):
            expert.enableExpertMode()
            try:
                if expert.setWatchdog(units, self.id) >= 0:
                    return
            finally:
                expert.disableExpertMode()
        raise DeviceError(
            f"device.driver {NAME!r}: dhd.expert.setWatchdog({units}) failed ({self._dhd.errorGetLastStr()}); "
            "for a device without DHD's watchdog set options.sdk_watchdog: false"
        )

    def close(self) -> None:
        """Force zero, force output off, device closed: each tried even if one before it failed
        (their return codes are not checked: nothing is left to do about one on the way out).
        Idempotent."""
        if self.id is None:
            return
        device, dhd = self.id, self._dhd
        try:
            dhd.setForce([0.0, 0.0, 0.0], device)
            self.force = 0.0
        finally:
            try:
                dhd.enableForce(False, device)
            finally:
                self.id = None
                dhd.close(device)

    # ------------------------------------------------------------ the loop's side

    def read(self) -> Reading:
        """The axis's position [m] and velocity [m/s] now (see the module's docstring)."""
        dhd, device = self._dhd, self._open_id()
        position = [0.0, 0.0, 0.0]
        self._check(dhd.getPosition(position, device), "dhd.getPosition")
        x, now = float(position[self.axis]), self.clock_ns()
        velocity = [0.0, 0.0, 0.0]
        if dhd.getLinearVelocity(velocity, device) >= 0:
            v = float(velocity[self.axis])
        elif self._last is not None and now > self._last[1]:
            v = (x - self._last[0]) / ((now - self._last[1]) * 1e-9)
        else:
            v = 0.0
        self._last = (x, now)
        self.sequence += 1
        return Reading(x, v, self.force, now, self.sequence)

    def write_force(self, force_n: float) -> None:
        """Force ``force_n`` [N] on the axis, zero on the others."""
        vector = [0.0, 0.0, 0.0]
        vector[self.axis] = float(force_n)
        self._check(self._dhd.setForce(vector, self._open_id()), "dhd.setForce")
        self.force = vector[self.axis]

    # ------------------------------------------------------------ internals

    def _open_id(self) -> int:
        if self.id is None:
            raise DeviceError(f"device.driver {NAME!r}: the device is not open")
        return self.id

    def _check(self, result: int, call: str) -> None:
        # DHD's successes are >= 0 (TIMEGUARD, MOTOR_SATURATED are positive); -1 is a failure
        if result < 0:
            raise DeviceError(f"device.driver {NAME!r}: {call} failed ({self._dhd.errorGetLastStr()})")
