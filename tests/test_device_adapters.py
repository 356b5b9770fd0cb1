"""The Touch (pyOpenHaptics) and Force Dimension (forcedimension-core) adapters against fake SDK modules.

No SDK and no device is installed here: each test puts fake modules into ``sys.modules`` with the
real packages' layout and function names (pyOpenHaptics's ``hd``, ``hd_callback``, ``hd_define``,
``hdu_matrix``; forcedimension-core's ``dhd``, ``dhd.expert``, ``constants``), as forcedimension-core's
own tests mock its ctypes calls. The fakes record every call, so these tests check what the adapters
ask of the SDK (which calls, in which order, in which units, on which axis) and what they make of
its answers; not what a real device or SDK does with it. OpenHaptics's servo scheduler is a
function the test calls (:meth:`FakeOpenHaptics.tick`), so the servo callback runs when the test
says, on the test's thread (one test also runs it from a thread standing in for the scheduler's).
"""

from __future__ import annotations

import ctypes
import importlib.abc
import importlib.util
import sys
import threading
from enum import IntEnum
from types import ModuleType

import pytest

from haptic_coop.peer.device import driver as device_driver
from haptic_coop.peer.device.driver import Context, DeviceError
from haptic_coop.peer.device.forcedimension import ForceDimensionDriver, watchdog_units
from haptic_coop.peer.device.openhaptics import TouchDriver
from haptic_coop.peer.device.safety import SafeDevice

# ------------------------------------------------------------------ shared


class Clock:
    """A test's clock: ``s()`` in seconds (SafeDevice's), ``ns()`` in nanoseconds (the drivers')."""

    def __init__(self, t: float = 100.0):
        self.t = t

    def s(self) -> float:
        return self.t

    def ns(self) -> int:
        return round(self.t * 1e9)


def _module(name: str, **attributes) -> ModuleType:
    module = ModuleType(name)
    module.__dict__.update(attributes)
    return module


def _install(monkeypatch, modules: dict[str, ModuleType | None]) -> None:
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)


class _FailingLoader(importlib.abc.Loader):
    """Imports ``name`` by raising ``error``: a package whose import loads a missing shared library."""

    def __init__(self, error: Exception):
        self.error = error

    def create_module(self, spec):
        return None

    def exec_module(self, module):
        raise self.error


class _FailingFinder(importlib.abc.MetaPathFinder):
    def __init__(self, name: str, error: Exception):
        self.name, self.error = name, error

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        return importlib.util.spec_from_loader(fullname, _FailingLoader(self.error))


def _fail_import(monkeypatch, name: str, error: Exception) -> None:
    monkeypatch.delitem(sys.modules, name, raising=False)
    monkeypatch.setattr(sys, "meta_path", [_FailingFinder(name, error), *sys.meta_path])


def _assert_one_line(err: DeviceError, *parts: str) -> None:
    text = str(err)
    assert "\n" not in text and "Traceback" not in text, text
    assert err.__cause__ is None, "no chained traceback"
    assert err.__context__ is None or err.__suppress_context__, "no chained traceback (raised from None)"
    for part in parts:
        assert part in text, text


def _names(calls: list[tuple], keep: set[str]) -> list[str]:
    return [c[0] for c in calls if c[0] in keep]


# ------------------------------------------------------------------ a fake pyOpenHaptics

HD_CURRENT_POSITION, HD_CURRENT_VELOCITY, HD_NOMINAL_MAX_FORCE = 0x2050, 0x2051, 0x2603  # hd_define's values
HD_INVALID_HANDLE = 0xFFFFFFFF
HD_CALLBACK_DONE, HD_CALLBACK_CONTINUE = 0, 1


class FakeOpenHaptics:
    """pyOpenHaptics's modules over one fake Touch. Every call is recorded in ``calls`` as
    ``(name, *args)``; ``force`` is what the device applies (the last ``set_force``, which, as in
    OpenHaptics, is refused outside a frame). The scheduler runs the scheduled callbacks only in
    :meth:`tick` (once when a callback is scheduled on a running scheduler, with ``tick_on_schedule``,
    as the real one would within a millisecond). Positions in mm, velocities in mm/s, forces in N."""

    def __init__(self, *, position_mm=(0.0, 0.0, 0.0), velocity_mm_s=(0.0, 0.0, 0.0), nominal_max_force=3.3):
        self.position_mm, self.velocity_mm_s = list(position_mm), list(velocity_mm_s)
        self.nominal_max_force = nominal_max_force
        self.init_handle = 0
        self.tick_on_schedule = True
        self.fail_reads = False
        self.calls: list[tuple] = []
        self.force = [0.0, 0.0, 0.0]
        self.callbacks: list = []
        self.running = self.in_frame = False

    # pyOpenHaptics.hd
    def init_device(self, name="Default Device"):
        self.calls.append(("init_device", name))
        return self.init_handle

    def get_error(self):
        return False

    def enable_force(self):
        self.calls.append(("enable_force",))

    def start_scheduler(self):
        self.calls.append(("start_scheduler",))
        self.running = True

    def stop_scheduler(self):
        self.calls.append(("stop_scheduler",))
        self.running = False

    def close_device(self, handle):
        self.calls.append(("close_device", handle))

    def get_current_device(self):
        return self.init_handle

    def begin_frame(self, handle):
        self.in_frame = True

    def end_frame(self, handle):
        self.in_frame = False

    def set_force(self, feedback):
        self.calls.append(("set_force", list(feedback)))
        if not self.in_frame:
            raise RuntimeError("set_force outside a haptic frame")
        self.force = list(feedback)

    def _get_doublev(self, code, dtype):
        self.calls.append(("_get_doublev", code))
        if code == HD_NOMINAL_MAX_FORCE:
            return dtype(self.nominal_max_force)
        if self.fail_reads:
            raise OSError("hdGetDoublev: device fault")
        return dtype(*{HD_CURRENT_POSITION: self.position_mm, HD_CURRENT_VELOCITY: self.velocity_mm_s}[code])

    # pyOpenHaptics.hd_callback
    def hd_callback(self, function):
        def _callback():  # as pyOpenHaptics's wrapper: a frame around the function, DONE on an HD error
            self.begin_frame(self.get_current_device())
            function()
            self.end_frame(self.get_current_device())
            return HD_CALLBACK_DONE if self.get_error() else HD_CALLBACK_CONTINUE

        return _callback

    def hdAsyncSheduler(self, callback):  # noqa: N802 — pyOpenHaptics's name (sic)
        self.calls.append(("hdAsyncSheduler", callback))
        self.callbacks.append(callback)
        if self.running and self.tick_on_schedule:
            self.tick()

    def tick(self) -> None:
        """One servo tick: every scheduled callback once (one that returns DONE is unscheduled)."""
        if self.running:
            self.callbacks = [cb for cb in self.callbacks if cb() == HD_CALLBACK_CONTINUE]

    def servo_thread(self) -> threading.Thread:
        """A thread standing in for OpenHaptics's own: ticks every ~1 ms until stop_scheduler()."""
        stop = threading.Event()

        def run():
            while self.running and not stop.wait(0.001):
                self.tick()

        return threading.Thread(target=run, daemon=True)

    def modules(self) -> dict[str, ModuleType]:
        define = _module(
            "pyOpenHaptics.hd_define",
            HD_CURRENT_POSITION=HD_CURRENT_POSITION,
            HD_CURRENT_VELOCITY=HD_CURRENT_VELOCITY,
            HD_NOMINAL_MAX_FORCE=HD_NOMINAL_MAX_FORCE,
            HD_INVALID_HANDLE=HD_INVALID_HANDLE,
            HD_CALLBACK_DONE=HD_CALLBACK_DONE,
            HD_CALLBACK_CONTINUE=HD_CALLBACK_CONTINUE,
            HDdouble=ctypes.c_double,
        )
        matrix = _module("pyOpenHaptics.hdu_matrix", hduVector3Dd=ctypes.c_double * 3)
        hd_names = "init_device get_error enable_force start_scheduler stop_scheduler close_device"
        hd_names += " get_current_device begin_frame end_frame set_force _get_doublev"
        hd = _module("pyOpenHaptics.hd", **vars(define), **{n: getattr(self, n) for n in hd_names.split()})
        hd.__name__ = "pyOpenHaptics.hd"
        callback = _module(
            "pyOpenHaptics.hd_callback", hd_callback=self.hd_callback, hdAsyncSheduler=self.hdAsyncSheduler
        )
        package = _module("pyOpenHaptics", __path__=[], hd=hd, hd_callback=callback, hd_define=define)
        package.hdu_matrix = matrix
        return {
            "pyOpenHaptics": package,
            "pyOpenHaptics.hd": hd,
            "pyOpenHaptics.hd_callback": callback,
            "pyOpenHaptics.hd_define": define,
            "pyOpenHaptics.hdu_matrix": matrix,
        }


@pytest.fixture
def touch(monkeypatch):
    fake = FakeOpenHaptics(position_mm=(12.5, -3.0, 7.0), velocity_mm_s=(40.0, 5.0, -2.5))
    _install(monkeypatch, fake.modules())
    return fake


def _touch(options=None, clock: Clock | None = None) -> TouchDriver:
    return TouchDriver(options or {}, Context(), clock_ns=(clock or Clock()).ns)


# ------------------------------------------------------------------ Touch


def test_touch_opens_in_order_with_zero_force_first_and_reports_the_nominal_max_force(touch):
    driver = _touch()
    assert driver.max_force_n == pytest.approx(3.3)
    driver.open()
    assert touch.calls[:3] == [
        ("init_device", "Default Device"),
        ("_get_doublev", HD_NOMINAL_MAX_FORCE),  # asked before any servo tick, for SafeDevice's limit
        ("enable_force",),
    ]
    order = [c[0] for c in touch.calls]
    assert order[:5] == ["init_device", "_get_doublev", "enable_force", "start_scheduler", "hdAsyncSheduler"]
    # then the first servo tick: position, velocity, and force zero (nothing written yet)
    assert touch.calls[5:8] == [
        ("_get_doublev", HD_CURRENT_POSITION),
        ("_get_doublev", HD_CURRENT_VELOCITY),
        ("set_force", [0.0, 0.0, 0.0]),
    ]
    driver.close()
    assert _names(touch.calls, {"stop_scheduler", "close_device"}) == ["stop_scheduler", "close_device"]


def test_touch_without_a_nominal_max_force_reports_none(monkeypatch):
    fake = FakeOpenHaptics(nominal_max_force=0.0)
    _install(monkeypatch, fake.modules())
    assert _touch().max_force_n is None
    assert SafeDevice(_touch(), force_limit_n=5.0).limit_n == 5.0


def test_touch_nominal_max_force_caps_safedevice_limit(touch):
    assert SafeDevice(_touch(), force_limit_n=5.0).limit_n == pytest.approx(3.3)


@pytest.mark.parametrize(("axis", "x_m", "v_m_s"), [(None, 0.0125, 0.040), (0, 0.0125, 0.040), (2, 0.007, -0.0025)])
def test_touch_reads_mm_as_m_on_the_configured_axis(touch, axis, x_m, v_m_s):
    clock = Clock()
    driver = _touch({"axis": axis}, clock)
    driver.open()
    reading = driver.read()
    assert reading.position_m == pytest.approx(x_m) and reading.velocity_m_s == pytest.approx(v_m_s)
    assert reading.time_ns == clock.ns() and reading.sequence == 1
    touch.position_mm[driver.axis] += 1.0  # 1 mm further
    clock.t += 0.001
    touch.tick()
    later = driver.read()
    assert later.position_m == pytest.approx(x_m + 0.001) and later.time_ns == clock.ns() and later.sequence == 2
    assert driver.read().sequence == 3  # one more at every read, a new tick or not
    driver.close()


def test_touch_write_force_is_applied_by_the_next_servo_tick_on_the_axis_only(touch):
    driver = _touch({"axis": 1})
    driver.open()
    driver.write_force(1.5)
    assert touch.force == [0.0, 0.0, 0.0]  # written is not applied: the servo thread applies it
    touch.tick()
    assert touch.force == [0.0, 1.5, 0.0]
    assert driver.read().force_n == 1.5
    driver.write_force(0.0)
    touch.tick()
    assert touch.force == [0.0, 0.0, 0.0]
    driver.close()  # zero is applied already: nothing to wait for


def test_touch_under_safedevice_clamps_ramps_estops_and_closes_at_zero(touch):
    clock = Clock()
    safe = SafeDevice(_touch({"axis": 0}, clock), force_limit_n=2.0, ramp_s=1.0, watchdog_s=1000.0, clock=clock.s)
    with safe:
        safe.arm()
        assert safe.command(0.0) == 0.0  # the ramp runs from here
        clock.t += 0.25  # a quarter into the ramp
        assert safe.command(10.0) == pytest.approx(0.5)
        touch.tick()
        assert touch.force == pytest.approx([0.5, 0.0, 0.0])
        clock.t += 1.0  # past the ramp
        assert safe.command(10.0) == 2.0
        touch.tick()
        assert touch.force == [2.0, 0.0, 0.0]
        safe.command(-10.0)
        touch.tick()
        assert touch.force == [-2.0, 0.0, 0.0]
        safe.estop()
        touch.tick()
        assert touch.force == [0.0, 0.0, 0.0]
        assert safe.command(10.0) == 0.0  # latched
        touch.tick()
        assert touch.force == [0.0, 0.0, 0.0]
    tail = [c for c in touch.calls if c[0] in {"set_force", "stop_scheduler", "close_device"}]
    assert tail[-3:] == [("set_force", [0.0, 0.0, 0.0]), ("stop_scheduler",), ("close_device", 0)]


def test_touch_close_waits_for_a_servo_tick_to_apply_zero_before_stopping(touch):
    driver = _touch({"servo_timeout_s": 1.0})
    driver.open()
    driver.write_force(1.0)
    touch.tick()
    assert touch.force == [1.0, 0.0, 0.0]
    servo = touch.servo_thread()
    servo.start()
    driver.close()  # the servo thread applies the zero close() asks for; then the scheduler stops
    servo.join(timeout=1.0)
    assert not servo.is_alive()
    tail = [c for c in touch.calls if c[0] in {"set_force", "stop_scheduler", "close_device"}]
    assert tail[-3:] == [("set_force", [0.0, 0.0, 0.0]), ("stop_scheduler",), ("close_device", 0)]
    driver.close()  # idempotent
    assert _names(touch.calls, {"close_device"}) == ["close_device"]


def test_touch_close_without_a_servo_tick_gives_up_after_the_timeout_and_still_closes(touch):
    driver = _touch({"servo_timeout_s": 0.02})
    driver.open()
    driver.write_force(1.0)
    touch.tick()
    driver.close()  # the scheduler is stuck (no tick): close waits 20 ms, then stops it and disables the device
    assert _names(touch.calls, {"stop_scheduler", "close_device"}) == ["stop_scheduler", "close_device"]


def test_touch_open_fails_in_one_line_and_disables_the_device_when_the_servo_never_ticks(touch):
    touch.tick_on_schedule = False
    driver = _touch({"servo_timeout_s": 0.01})
    with pytest.raises(DeviceError) as err:
        driver.open()
    _assert_one_line(err.value, "device.driver 'touch':", "no servo tick")
    assert _names(touch.calls, {"stop_scheduler", "close_device"}) == ["stop_scheduler", "close_device"]


def test_touch_read_fails_when_the_servo_loop_is_silent_or_failed(touch):
    clock = Clock()
    driver = _touch({"servo_timeout_s": 0.1}, clock)
    driver.open()
    driver.read()
    clock.t += 0.2  # no tick for 200 ms: the scheduler stopped
    with pytest.raises(DeviceError) as err:
        driver.read()
    _assert_one_line(err.value, "no servo sample for more than 100 ms")
    driver.write_force(1.0)
    touch.fail_reads = True
    touch.tick()
    assert touch.force == [0.0, 0.0, 0.0]  # the failing tick applied zero, not the 1 N
    with pytest.raises(DeviceError) as err:
        driver.read()
    _assert_one_line(err.value, "servo callback failed", "device fault")
    touch.fail_reads = False
    touch.tick()
    assert touch.force == [0.0, 0.0, 0.0]  # latched: the 1 N is not applied after a failed tick


def test_touch_init_failure_is_one_line(touch):
    touch.init_handle = HD_INVALID_HANDLE
    with pytest.raises(DeviceError) as err:
        _touch({"device_name": "Left"})
    _assert_one_line(err.value, "device.driver 'touch':", "'Left'")


@pytest.mark.parametrize("options", [{"axis": 3}, {"axis": True}, {"axis": "x"}, {"frobnicate": 1}])
def test_touch_bad_options_are_one_line_device_errors_through_create(touch, options):
    with pytest.raises(DeviceError) as err:
        device_driver.create("touch", options, Context())
    _assert_one_line(err.value, "device.driver 'touch':")


def test_touch_missing_sdk_is_one_line(monkeypatch):
    _install(monkeypatch, {"pyOpenHaptics": None})
    for make in (lambda: TouchDriver({}, Context()), lambda: device_driver.create("touch", {}, Context())):
        with pytest.raises(DeviceError) as err:
            make()
        assert str(err.value) == (
            "device.driver 'touch': the pyOpenHaptics package is not installed (pip install 'haptic-coop[touch]'); "
            "it needs the OpenHaptics SDK and a Touch device"
        )
        _assert_one_line(err.value)


def test_touch_missing_openhaptics_library_is_one_line(monkeypatch):
    _install(monkeypatch, {"pyOpenHaptics": _module("pyOpenHaptics", __path__=[])})
    _fail_import(monkeypatch, "pyOpenHaptics.hd", OSError("libHD.so: cannot open shared object file: No such file"))
    with pytest.raises(DeviceError) as err:
        TouchDriver({}, Context())
    _assert_one_line(err.value, "device.driver 'touch':", "libHD", "OpenHaptics SDK")


# ------------------------------------------------------------------ a fake forcedimension_core


class ErrorNum(IntEnum):
    """forcedimension_core.constants.ErrorNum's values (a subset)."""

    NO_ERROR = 0
    NO_DEVICE_FOUND = 5
    NOT_AVAILABLE = 6
    TIMEOUT = 7
    EXPERT_MODE_DISABLED = 9


class FakeDHD:
    """forcedimension_core's ``dhd``, ``dhd.expert`` and ``constants`` over one fake device. Every
    call is recorded in ``calls`` as ``(name, *args)``; ``force`` is what the device applies (zero
    while force output is off). Positions in m, velocities in m/s, forces in N; DHD's return codes
    (-1: failed, the reason in errorGetLast)."""

    def __init__(self, *, position_m=(0.0, 0.0, 0.0), velocity_m_s=(0.0, 0.0, 0.0)):
        self.position_m, self.velocity_m_s = list(position_m), list(velocity_m_s)
        self.velocity_ok = True
        self.device_id = 0  # what open() returns (-1: no device)
        self.watchdog_needs_expert = False
        self.watchdog_supported = True
        self.calls: list[tuple] = []
        self.error = ErrorNum.NO_ERROR
        self.commanded = [0.0, 0.0, 0.0]
        self.enabled = self.expert = False
        self.watchdog: int | None = None

    @property
    def force(self) -> list[float]:
        return list(self.commanded) if self.enabled else [0.0, 0.0, 0.0]

    def _fail(self, error: ErrorNum) -> int:
        self.error = error
        return -1

    # dhd
    def open(self):
        self.calls.append(("open",))
        return self.device_id if self.device_id >= 0 else self._fail(ErrorNum.NO_DEVICE_FOUND)

    def openID(self, index):  # noqa: N802 — forcedimension_core's name
        self.calls.append(("openID", index))
        return index

    def close(self, ID=-1):  # noqa: N803
        self.calls.append(("close", ID))
        return 0

    def enableForce(self, enable, ID=-1):  # noqa: N802, N803
        self.calls.append(("enableForce", enable, ID))
        self.enabled = bool(enable)
        return 0

    def setForce(self, f, ID=-1):  # noqa: N802, N803
        self.calls.append(("setForce", list(f), ID))
        self.commanded = [float(f[0]), float(f[1]), float(f[2])]
        return 0

    def getPosition(self, out, ID=-1):  # noqa: N802, N803
        self.calls.append(("getPosition", ID))
        out[0], out[1], out[2] = self.position_m
        return 0

    def getLinearVelocity(self, out, ID=-1):  # noqa: N802, N803
        self.calls.append(("getLinearVelocity", ID))
        if not self.velocity_ok:
            return self._fail(ErrorNum.TIMEOUT)
        out[0], out[1], out[2] = self.velocity_m_s
        return 0

    def errorGetLast(self):  # noqa: N802
        return self.error

    def errorGetLastStr(self):  # noqa: N802
        return self.error.name.lower().replace("_", " ")

    # dhd.expert
    def setWatchdog(self, duration, ID=-1):  # noqa: N802, N803
        self.calls.append(("setWatchdog", duration, ID))
        if not self.watchdog_supported:
            return self._fail(ErrorNum.NOT_AVAILABLE)
        if self.watchdog_needs_expert and not self.expert:
            return self._fail(ErrorNum.EXPERT_MODE_DISABLED)
        self.watchdog = duration
        return 0

    def enableExpertMode(self):  # noqa: N802
        self.calls.append(("enableExpertMode",))
        self.expert = True
        return 0

    def disableExpertMode(self):  # noqa: N802
        self.calls.append(("disableExpertMode",))
        self.expert = False
        return 0

    def modules(self) -> dict[str, ModuleType]:
        constants = _module("forcedimension_core.constants", ErrorNum=ErrorNum, TIMEGUARD=1, MOTOR_SATURATED=2)
        expert = _module(
            "forcedimension_core.dhd.expert",
            **{n: getattr(self, n) for n in ("setWatchdog", "enableExpertMode", "disableExpertMode")},
        )
        names = "open openID close enableForce setForce getPosition getLinearVelocity errorGetLast errorGetLastStr"
        dhd = _module(
            "forcedimension_core.dhd", __path__=[], expert=expert, **{n: getattr(self, n) for n in names.split()}
        )
        package = _module("forcedimension_core", __path__=[], dhd=dhd, constants=constants)
        return {
            "forcedimension_core": package,
            "forcedimension_core.dhd": dhd,
            "forcedimension_core.dhd.expert": expert,
            "forcedimension_core.constants": constants,
        }


@pytest.fixture
def dhd(monkeypatch):
    fake = FakeDHD(position_m=(0.0125, -0.02, 0.03), velocity_m_s=(0.04, 0.05, -0.06))
    _install(monkeypatch, fake.modules())
    return fake


def _fd(options=None, clock: Clock | None = None) -> ForceDimensionDriver:
    return ForceDimensionDriver(options or {}, Context(), clock_ns=(clock or Clock()).ns)


# ------------------------------------------------------------------ Force Dimension

LIFECYCLE = {"open", "openID", "setForce", "setWatchdog", "enableExpertMode", "disableExpertMode", "enableForce"}


def test_fd_opens_zero_force_watchdog_then_enable_and_closes_zero_first(dhd):
    driver = _fd()
    assert driver.max_force_n is None
    driver.open()
    assert [c for c in dhd.calls if c[0] in LIFECYCLE] == [
        ("open",),
        ("setForce", [0.0, 0.0, 0.0], 0),
        ("setWatchdog", 80, 0),  # 10 ms in 125 µs units
        ("enableForce", True, 0),
    ]
    assert dhd.watchdog == 80 and dhd.enabled
    driver.close()
    assert dhd.calls[-3:] == [("setForce", [0.0, 0.0, 0.0], 0), ("enableForce", False, 0), ("close", 0)]
    driver.close()  # idempotent
    assert _names(dhd.calls, {"close"}) == ["close"]


def test_fd_watchdog_period_device_index_and_expert_mode(dhd):
    dhd.watchdog_needs_expert = True
    driver = _fd({"watchdog_s": 0.02, "device_index": 1})
    driver.open()
    assert [c for c in dhd.calls if c[0] in LIFECYCLE] == [
        ("openID", 1),
        ("setForce", [0.0, 0.0, 0.0], 1),
        ("setWatchdog", 160, 1),
        ("enableExpertMode",),
        ("setWatchdog", 160, 1),
        ("disableExpertMode",),
        ("enableForce", True, 1),
    ]
    assert dhd.watchdog == 160 and not dhd.expert
    assert watchdog_units(0.001) == 8 and watchdog_units(255 * 125e-6) == 255 and watchdog_units(1e-5) == 1


def test_fd_without_sdk_watchdog_fails_closed_unless_told(dhd):
    dhd.watchdog_supported = False
    driver = _fd()
    with pytest.raises(DeviceError) as err:
        driver.open()
    _assert_one_line(err.value, "device.driver 'forcedimension':", "setWatchdog(80)", "sdk_watchdog: false")
    assert ("enableForce", True, 0) not in dhd.calls
    assert dhd.calls[-3:] == [("setForce", [0.0, 0.0, 0.0], 0), ("enableForce", False, 0), ("close", 0)]
    dhd.calls.clear()
    _fd({"sdk_watchdog": False}).open()
    assert _names(dhd.calls, {"setWatchdog"}) == [] and dhd.enabled


@pytest.mark.parametrize(("axis", "x_m", "v_m_s"), [(None, 0.0125, 0.04), (1, -0.02, 0.05), (2, 0.03, -0.06)])
def test_fd_reads_metres_and_the_sdk_velocity_on_the_configured_axis(dhd, axis, x_m, v_m_s):
    clock = Clock()
    driver = _fd({"axis": axis}, clock)
    driver.open()
    reading = driver.read()
    assert (reading.position_m, reading.velocity_m_s) == (pytest.approx(x_m), pytest.approx(v_m_s))
    assert reading.time_ns == clock.ns() and reading.sequence == 1 and driver.read().sequence == 2
    assert _names(dhd.calls, {"getPosition", "getLinearVelocity"}) == ["getPosition", "getLinearVelocity"] * 2


def test_fd_velocity_falls_back_to_a_finite_difference_without_an_sdk_estimate(dhd):
    dhd.velocity_ok = False
    clock = Clock()
    driver = _fd({}, clock)
    driver.open()
    assert driver.read().velocity_m_s == 0.0  # nothing to difference yet
    dhd.position_m[0] += 0.002
    clock.t += 0.001
    assert driver.read().velocity_m_s == pytest.approx(2.0)  # 2 mm in 1 ms


def test_fd_write_force_reaches_the_device_on_the_axis_only(dhd):
    driver = _fd({"axis": 2})
    driver.open()
    driver.write_force(1.25)
    assert dhd.calls[-1] == ("setForce", [0.0, 0.0, 1.25], 0) and dhd.force == [0.0, 0.0, 1.25]
    assert driver.read().force_n == 1.25


def test_fd_under_safedevice_clamps_ramps_estops_and_closes_at_zero(dhd):
    clock = Clock()
    safe = SafeDevice(_fd({"axis": 0}, clock), force_limit_n=2.0, ramp_s=1.0, watchdog_s=1000.0, clock=clock.s)
    assert safe.limit_n == 2.0
    with safe:
        safe.arm()
        assert safe.command(0.0) == 0.0  # the ramp runs from here
        clock.t += 0.5
        assert safe.command(10.0) == pytest.approx(1.0)  # half-way up the ramp
        assert dhd.force == pytest.approx([1.0, 0.0, 0.0])
        clock.t += 1.0
        safe.command(10.0)
        assert dhd.force == [2.0, 0.0, 0.0]
        safe.command(-10.0)
        assert dhd.force == [-2.0, 0.0, 0.0]
        safe.estop()
        assert dhd.force == [0.0, 0.0, 0.0]
        safe.command(10.0)
        assert dhd.commanded == [0.0, 0.0, 0.0]  # latched
    assert dhd.calls[-3:] == [("setForce", [0.0, 0.0, 0.0], 0), ("enableForce", False, 0), ("close", 0)]
    assert not dhd.enabled and dhd.commanded == [0.0, 0.0, 0.0]


def test_fd_no_device_is_one_line(dhd):
    dhd.device_id = -1
    with pytest.raises(DeviceError) as err:
        _fd().open()
    _assert_one_line(err.value, "device.driver 'forcedimension':", "no device found")


@pytest.mark.parametrize(
    "options",
    [{"axis": -1}, {"watchdog_s": 0.05}, {"watchdog_s": 0}, {"device_index": -2}, {"sdk_watchdog": "no"}, {"gain": 2}],
)
def test_fd_bad_options_are_one_line_device_errors_through_create(dhd, options):
    with pytest.raises(DeviceError) as err:
        device_driver.create("forcedimension", options, Context())
    _assert_one_line(err.value, "device.driver 'forcedimension':")


def test_fd_missing_sdk_is_one_line(monkeypatch):
    _install(monkeypatch, {"forcedimension_core": None})
    for make in (
        lambda: ForceDimensionDriver({}, Context()),
        lambda: device_driver.create("forcedimension", {}, Context()),
    ):
        with pytest.raises(DeviceError) as err:
            make()
        _assert_one_line(err.value, "device.driver 'forcedimension':", "pip install 'haptic-coop[forcedimension]'")
        assert "forcedimension-core package is not installed" in str(err.value)


def test_fd_missing_dhd_library_is_one_line(monkeypatch):
    message = "There were problems loading libdrd. Check if you have it installed properly."
    _fail_import(monkeypatch, "forcedimension_core", ImportError(message))
    with pytest.raises(DeviceError) as err:
        ForceDimensionDriver({}, Context())
    _assert_one_line(err.value, "device.driver 'forcedimension':", "libdrd", "FDSDK")


def test_a_time_option_out_of_range_is_named(touch):
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"^watchdog_s: must be a time > 0 s, got "):
            watchdog_units(bad)
        with pytest.raises(ValueError, match=r"^servo_timeout_s: must be a time > 0 s, got "):
            _touch({"servo_timeout_s": bad})
    with pytest.raises(ValueError, match=r"^watchdog_s: DHD's watchdog is at most 0.031875 s \(255 × 125 µs\)"):
        watchdog_units(0.04)
