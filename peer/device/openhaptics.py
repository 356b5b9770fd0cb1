"""``driver: touch``: a 3D Systems Touch / Geomagic Touch through OpenHaptics's HD API (pyOpenHaptics).

OpenHaptics does device I/O in a servo thread of its own (~1 kHz): its scheduler calls a callback
that reads the device and sets its force inside a haptic frame, and nothing else may. So this
driver does not talk to the device from the peer's loop at all: its servo callback
(:meth:`TouchDriver._servo`) samples one axis (``axis``: 0, 1 or 2 for x, y, z) into a latest-state
slot and applies, on that axis only, the latest force :meth:`TouchDriver.write_force` left in a
force slot; :meth:`TouchDriver.read` returns the latest sample. Each slot is one tuple, replaced
in one assignment, so the two threads never see half of one.

Units: OpenHaptics reports position in mm and velocity in mm/s (converted here to m and m/s);
its forces are in N, as this interface's. ``max_force_n`` is the device's HD_NOMINAL_MAX_FORCE [N]
(None if it reports none). Because SafeDevice takes ``max_force_n`` when it is built, before
``open()``, the device is initialised (hdInitDevice) in the constructor; ``open()`` starts the
servo loop and force output, ``close()`` disables the device (also one never opened).

Force zero first on the way out holds for a servo-loop device too: ``close()`` waits, at most
``servo_timeout_s``, for a servo tick that has applied force zero before it stops the scheduler.
The same ``servo_timeout_s`` (default 0.1 s) bounds the wait for the first sample in ``open()``,
and :meth:`TouchDriver.read` raises DeviceError when the newest sample is older (the scheduler
stopped: pyOpenHaptics's callback wrapper ends the callback on an HD error, e.g. a force over
the device's maximum); a tick that fails latches force zero for every later tick. Times are this
host's monotonic clock [ns] (``clock_ns``; tests pass theirs); a reading's is its servo tick's.

pyOpenHaptics (github.com/mikelitu/pyOpenHaptics) is a thin ctypes wrapper; the calls used are
``hd.init_device``, ``hd.get_error``, ``hd.enable_force``, ``hd.start_scheduler``,
``hd.set_force``, ``hd.stop_scheduler``, ``hd.close_device``, ``hd_callback.hd_callback`` and
``hd_callback.hdAsyncSheduler`` (sic), and ``hd._get_doublev`` with ``hd_define``'s
HD_CURRENT_POSITION, HD_CURRENT_VELOCITY and HD_NOMINAL_MAX_FORCE: the package has no public
getter for those (private, so pinned by tests/test_device_adapters.py's fake, not by the SDK).
"""

from __future__ import annotations

import importlib
import math
import threading
import time
from typing import Any, Callable, NamedTuple

from haptic_coop.peer.device.driver import (
    Context,
    DeviceError,
    Reading,
    axis_of,
    given_options,
    one_line,
    positive_time,
)

__all__ = ["TouchDriver"]

NAME = "touch"
MM = 1e-3  # OpenHaptics's mm (mm/s) in m (m/s)
DEFAULT_SERVO_TIMEOUT_S = 0.1  # 100 servo ticks at 1 kHz
_OPTIONS = {"axis", "device_name", "servo_timeout_s"}
_MISSING = (
    f"device.driver {NAME!r}: the pyOpenHaptics package is not installed (pip install 'haptic-coop[touch]'); "
    "it needs the OpenHaptics SDK and a Touch device"
)


class _Sample(NamedTuple):
    """One servo tick's view of the axis."""

    position_m: float
    velocity_m_s: float
    force_n: float  # the force this tick applied [N]
    time_ns: int  # when the tick sampled the device (host monotonic clock)
    request: int  # the write_force request the tick applied (0: none yet)


def _sdk() -> tuple[Any, Any, Any, Any]:
    """pyOpenHaptics's modules (hd, hd_callback, hd_define, hdu_matrix), or DeviceError (one line)."""
    try:
        importlib.import_module("pyOpenHaptics")  # first: a missing package is then named as such
        return tuple(  # type: ignore[return-value]
            importlib.import_module(f"pyOpenHaptics.{m}") for m in ("hd", "hd_callback", "hd_define", "hdu_matrix")
        )
    except ModuleNotFoundError as exc:
        if exc.name in ("pyOpenHaptics", None):
            raise DeviceError(_MISSING) from None
        raise DeviceError(f"device.driver {NAME!r}: pyOpenHaptics cannot be imported ({one_line(exc)})") from None
    except OSError as exc:  # pyOpenHaptics loads libHD.so / HD.dll when imported
        raise DeviceError(
            f"device.driver {NAME!r}: the OpenHaptics library (libHD) cannot be loaded ({one_line(exc)}); "
            "install the OpenHaptics SDK and the Touch device drivers"
        ) from None


class TouchDriver:
    """See the module's docstring. ``options``: ``axis`` (0), ``device_name`` (OpenHaptics's
    configured name, ``"Default Device"``), ``servo_timeout_s`` (0.1 s)."""

    def __init__(
        self,
        options: dict[str, Any] | None = None,
        context: Context | None = None,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ):
        o = given_options(options, _OPTIONS, NAME)
        self.axis = axis_of(o.get("axis"))
        self.device_name = str(o.get("device_name", "Default Device"))
        self.servo_timeout_s = positive_time("servo_timeout_s", o.get("servo_timeout_s", DEFAULT_SERVO_TIMEOUT_S))
        self.clock_ns = clock_ns
        self.sequence = 0
        self.running = False
        # what write_force asked last: (its number, the force [N], the number of the last non-zero one)
        self._requested = (0, 0.0, 0)
        self._sample: _Sample | None = None
        self._servo_error: str | None = None
        self._ticked = threading.Condition()
        self._callback: Any = None  # the ctypes callback: kept referenced while the scheduler may call it
        self._hd, self._hd_callback, self._define, self._matrix = _sdk()
        self._handle: Any = self._init_device()
        self.max_force_n: float | None = self._nominal_max_force()

    # ------------------------------------------------------------ life cycle

    def _init_device(self) -> Any:
        invalid = self._define.HD_INVALID_HANDLE
        try:
            handle = self._hd.init_device(self.device_name)  # None or HD_INVALID_HANDLE when it fails
            why = "" if handle not in (None, invalid) and not self._hd_error() else "HD error"
        except Exception as exc:  # noqa: BLE001 — a ctypes SDK fails in many ways; say it in one line
            handle, why = None, one_line(exc)
        if why:
            if handle not in (None, invalid):
                self._hd.close_device(handle)
            raise DeviceError(
                f"device.driver {NAME!r}: OpenHaptics cannot initialise device {self.device_name!r} ({why}); "
                "is the Touch connected, configured (Touch Setup) and calibrated?"
            )
        return handle

    def _nominal_max_force(self) -> float | None:
        try:
            value = float(self._hd._get_doublev(self._define.HD_NOMINAL_MAX_FORCE, self._define.HDdouble).value)
        except Exception:  # noqa: BLE001 — no such getter, or the SDK refuses: unknown, SafeDevice's limit alone
            return None
        return value if math.isfinite(value) and value > 0 else None

    def open(self) -> None:
        """Force output on and the servo callback scheduled; returns once it has sampled the device
        (DeviceError, device disabled again, if it has not within ``servo_timeout_s``)."""
        if self._handle is None:
            raise DeviceError(f"device.driver {NAME!r}: open() after close()")

        def servo() -> None:  # a plain function: hd_callback's functools.wraps expects one
            self._servo()

        try:
            self._callback = self._hd_callback.hd_callback(servo)
            self._hd.enable_force()  # the force slot is zero, so the first frame applies zero
            self._hd.start_scheduler()
            self.running = True
            if self._hd_error():
                raise DeviceError(f"device.driver {NAME!r}: the OpenHaptics scheduler did not start (HD error)")
            self._hd_callback.hdAsyncSheduler(self._callback)
            with self._ticked:
                first = self._ticked.wait_for(lambda: self._sample is not None, self.servo_timeout_s)
            if not first:
                raise DeviceError(
                    f"device.driver {NAME!r}: no servo tick within {self.servo_timeout_s:g} s of starting the "
                    "OpenHaptics scheduler"
                )
        except DeviceError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 — a ctypes SDK fails in many ways; say it in one line
            self.close()
            raise DeviceError(f"device.driver {NAME!r}: OpenHaptics failed to start ({one_line(exc)})") from None
        except BaseException:
            self.close()
            raise

    def _hd_error(self) -> bool:
        """An HD error is pending (pyOpenHaptics prints it); its get_error raises on codes it has no
        exception for, which is an error too."""
        try:
            return bool(self._hd.get_error())
        except Exception:  # noqa: BLE001
            return True

    def close(self) -> None:
        """Force zero applied by a servo tick (waited for, at most ``servo_timeout_s``), then the
        scheduler stopped and the device disabled. Idempotent."""
        if self._handle is None:
            return
        try:
            if self.running:
                self.write_force(0.0)
                with self._ticked:
                    self._ticked.wait_for(self._zero_applied, self.servo_timeout_s)
                self.running = False
                self._hd.stop_scheduler()
        finally:
            handle, self._handle = self._handle, None
            self._hd.close_device(handle)

    # ------------------------------------------------------------ the loop's side

    def read(self) -> Reading:
        """The newest servo sample of the axis [m, m/s, N]; DeviceError if the servo loop failed or
        has been silent for more than ``servo_timeout_s``."""
        s = self._sample
        if self._servo_error is not None:
            raise DeviceError(f"device.driver {NAME!r}: the servo callback failed ({self._servo_error})")
        if s is None or self.clock_ns() - s.time_ns > self.servo_timeout_s * 1e9:
            raise DeviceError(
                f"device.driver {NAME!r}: no servo sample for more than {self.servo_timeout_s * 1000:g} ms "
                "(the OpenHaptics scheduler is not running, or stopped on an HD error)"
            )
        self.sequence += 1
        return Reading(s.position_m, s.velocity_m_s, s.force_n, s.time_ns, self.sequence)

    def write_force(self, force_n: float) -> None:
        """Leave ``force_n`` [N] for the next servo tick to apply on the axis."""
        number, _, nonzero = self._requested
        force = float(force_n)
        self._requested = (number + 1, force, number + 1 if force != 0.0 else nonzero)

    def _zero_applied(self) -> bool:
        """A servo tick has applied force zero, and no non-zero force was asked for after the one it applied."""
        s = self._sample
        return s is not None and s.force_n == 0.0 and s.request >= self._requested[2]

    # ------------------------------------------------------------ the servo thread's side

    def _servo(self) -> None:
        """One servo tick, in OpenHaptics's scheduler thread inside a frame (hd_callback's wrapper
        begins and ends it): sample the axis, apply the latest force. It must not raise (the
        scheduler would drop the callback unseen): a failure applies zero and is kept for read()."""
        request, force, _ = self._requested
        if self._servo_error is not None:
            force = 0.0  # latched: after a failed tick the device gets no force again
        hd, d = self._hd, self._define
        try:
            position = hd._get_doublev(d.HD_CURRENT_POSITION, self._matrix.hduVector3Dd)[self.axis]
            velocity = hd._get_doublev(d.HD_CURRENT_VELOCITY, self._matrix.hduVector3Dd)[self.axis]
            vector = [0.0, 0.0, 0.0]
            vector[self.axis] = force
            hd.set_force(vector)
            sample = _Sample(position * MM, velocity * MM, force, self.clock_ns(), request)
        except Exception as exc:  # noqa: BLE001 — anything: the device must not keep a force
            self._servo_error = one_line(exc)
            try:
                hd.set_force([0.0, 0.0, 0.0])
            except Exception:  # noqa: BLE001 — already failing; the error above is the one to report
                pass
            return
        with self._ticked:
            self._sample = sample
            self._ticked.notify_all()
