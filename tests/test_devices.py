"""Devices in the loop (peer.device): the safety layer with a fake driver, the replay driver's timing,
the config's rules, and real peers with a device that is read.

* Safety: the force limit (and the device's own maximum), the ramp from the first command, the
  watchdog (a stalled loop: force zero within its period, back through the ramp after), the
  latched e-stop, force zero before the driver is closed and on a signal.
* Replay: a lockstep run whose user 0 replays the device of an earlier lockstep run (the rest of
  the config the same) reproduces that run's copies to the bit; its own reference, which takes
  the recorded device as the user's input, is exact too.
"""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest
from _runhelp import assert_no_peer_left, config

from haptic_coop.orchestrator.analysis.human_force import estimated_human_force
from haptic_coop.orchestrator.analysis.reference import recorded_devices, simulate
from haptic_coop.orchestrator.cli.main import main as cli_main
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.orchestrator.report.plots import run_title
from haptic_coop.peer.device.check import check
from haptic_coop.peer.device.driver import DeviceError
from haptic_coop.peer.device.fake import FakeDevice
from haptic_coop.peer.device.replay import ReplayDriver, recorded_readings
from haptic_coop.peer.device.safety import SafeDevice
from haptic_coop.peer.process import main as peer_main


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _safe(fake: FakeDevice, clock=None, **kw) -> SafeDevice:
    kw.setdefault("watchdog_s", 3600.0)  # off, unless the test is the watchdog's
    return SafeDevice(fake, clock=clock or time.monotonic, **kw).open()


def test_the_force_is_limited_ramped_and_never_above_the_devices_own_maximum():
    clock, fake = Clock(), FakeDevice({"max_force_n": 1.5})
    dev = _safe(fake, clock, force_limit_n=2.0, ramp_s=1.0)
    assert dev.limit_n == 1.5  # the device's nominal maximum wins over a higher limit
    assert dev.command(10.0) == 0.0  # not armed: nothing
    dev.arm()
    clock.t += 30.0  # a run arms before its first tick: the ramp starts at the first command
    assert dev.command(10.0) == 0.0
    clock.t += 0.5
    assert dev.command(1.0) == pytest.approx(0.5) and dev.command(-10.0) == pytest.approx(-0.75)
    clock.t += 0.6
    assert dev.command(10.0) == 1.5 and dev.command(float("nan")) == 0.0
    assert [f for _, f in fake.writes][-2:] == [1.5, 0.0]
    dev.close()


def test_an_estop_latches_until_armed_again_and_close_zeroes_first():
    fake = FakeDevice()
    dev = _safe(fake, force_limit_n=5.0, ramp_s=0.0)
    dev.arm()
    assert dev.command(2.0) == 2.0
    dev.estop()
    assert fake.force == 0.0 and dev.command(2.0) == 0.0 and dev.tripped == "e-stop"
    dev.arm()
    assert dev.command(2.0) == 2.0
    dev.close()
    assert fake.writes[-1][1] == 0.0 and fake.closed


def test_a_stalled_loop_gets_force_zero_within_the_watchdogs_period_then_the_ramp_again():
    fake = FakeDevice()
    dev = SafeDevice(fake, force_limit_n=5.0, ramp_s=0.05, watchdog_s=0.05).open()
    try:
        dev.arm()
        end = time.monotonic() + 0.08
        while time.monotonic() < end:  # a loop commanding every 5 ms: ramped up, never tripped
            dev.command(3.0)
            time.sleep(0.005)
        assert dev.command(3.0) == 3.0 and dev.watchdog_trips == 0
        last = time.monotonic()
        time.sleep(0.3)  # the stall
        zero_at = [t for t, f in fake.writes if f == 0.0 and t > last]
        assert zero_at and zero_at[0] - last <= 0.05 + 0.05 / 4 + 0.03, zero_at  # + its period and the scheduler
        assert dev.watchdog_trips == 1 and fake.force == 0.0
        assert 0.0 <= dev.command(3.0) < 0.5  # back through the ramp, not the stale force
    finally:
        dev.close()


def test_a_signal_zeroes_the_force_before_anything_else(monkeypatch):
    fake = FakeDevice()
    dev = _safe(fake, force_limit_n=5.0, ramp_s=0.0)
    dev.arm()
    dev.command(4.0)
    monkeypatch.setattr(peer_main, "_DEVICE", dev)
    monkeypatch.setattr(peer_main, "leave_within", lambda *a: None)
    with pytest.raises(SystemExit):
        peer_main._terminate(signal.SIGTERM, None)
    assert fake.force == 0.0 and dev.tripped == "signal"
    dev.arm()
    dev.command(4.0)
    with pytest.raises(KeyboardInterrupt):
        peer_main._interrupt(signal.SIGINT, None)
    assert fake.force == 0.0
    dev.close()


def test_replay_reads_what_the_recorded_update_read(tmp_path):
    cfg = config("three_users_avg.yaml", "duration_s=0.05")
    ref = simulate(cfg)
    np.savez(tmp_path / "trace.npz", x_device=ref.x_device, v_device=ref.v_device)
    (tmp_path / "summary.json").write_text(json.dumps({"config": cfg}))
    x, v = recorded_readings(tmp_path, 0, 1000.0)
    assert x[0] == ref.x_device[0, 0] and np.array_equal(x[1:], ref.x_device[:-1, 0])  # the model's: row k - 1
    as_device = dict(cfg, users=[dict(cfg["users"][0], device={"driver": "fake"}), *cfg["users"][1:]])
    (tmp_path / "summary.json").write_text(json.dumps({"config": as_device}))
    x, v = recorded_readings(tmp_path / "trace.npz", 0, 1000.0)
    assert np.array_equal(x, ref.x_device[:, 0])  # a driver's: row k is what update k read
    csv = tmp_path / "hand.csv"
    csv.write_text("t,x\n0,0\n0.002,0.004\n")
    driver = ReplayDriver({"source": str(csv)}, None)
    got = [driver.read() for _ in range(4)]
    assert [r.position_m for r in got] == [0.002, 0.004, 0.004, 0.004]  # ticks 1, 2, then held
    assert got[0].velocity_m_s == pytest.approx(2.0) and [r.sequence for r in got] == [1, 2, 3, 4]
    with pytest.raises(ValueError, match="source_user: .* has users 0 … 2, got 7"):
        recorded_readings(tmp_path, 7, 1000.0)


@pytest.mark.parametrize(
    "sets, message",
    [
        (["users[0].device={driver: nope}"], r"users\[0\]\.device: driver: must be one of 'model'"),
        (["users[0].device={driver: 'lab_gone:Hand'}", "users[0].force_n=null"], "cannot import lab_gone"),
        (["users[0].device={driver: 'haptic_coop.peer.device.fake:Nope'}"], r"device\.fake has no Nope$"),
        (["users[0].device={driver: replay}", "users[0].force_n=null"], "source: driver 'replay' needs one"),
        (["users[0].device={driver: fake}"], "force_n: the user's device is driver 'fake'"),
        (["users[0].device={mass_kg: 1, source: x}"], "source: only for a device driver"),
        (["users[0].device={driver: touch}", "users[0].force_n=null", "clock=lockstep"], "takes clock realtime"),
    ],
)
def test_a_device_config_that_cannot_work_is_one_line(sets, message):
    with pytest.raises((ConfigError, DeviceError), match=message):
        config("three_users_avg.yaml", *sets)


@pytest.mark.processes
def test_a_run_replaying_an_earlier_runs_device_reproduces_its_copies_to_the_bit(tmp_path):
    first = config("three_users_avg.yaml", "clock=lockstep", "duration_s=1.0")
    a = execute(first, run_dir=tmp_path / "a")
    assert a.summary["exit_status"] == 0
    np.savez(tmp_path / "a" / "trace.npz", x_device=a.trace.x_device, v_device=a.trace.v_device)
    (tmp_path / "a" / "summary.json").write_text(json.dumps(a.summary))
    sets = [f"users[0].device={{driver: replay, source: {tmp_path / 'a'}}}", "users[0].force_n=null"]
    second = config("three_users_avg.yaml", "clock=lockstep", "duration_s=1.0", *sets)
    b = execute(second)
    s = b.summary
    assert s["exit_status"] == 0 and s["verdict"]["ok"], s["error"]
    assert np.array_equal(b.trace.x_copy, a.trace.x_copy) and np.array_equal(b.trace.v_copy, a.trace.v_copy)
    assert np.array_equal(b.trace.x_device[1:, 0], a.trace.x_device[:-1, 0])  # what each update read
    assert s["reference_max_error_m"] == 0.0  # the reference takes the recorded device as the input
    assert np.array_equal(simulate(second, devices=recorded_devices(second, b.trace)).x_copy, b.trace.x_copy)
    assert_no_peer_left(s)


def test_device_check_reads_then_pushes_within_the_limit_and_leaves_force_zero():
    fake = FakeDevice()
    dev = SafeDevice(fake, force_limit_n=0.1, ramp_s=0.0, watchdog_s=3600.0)
    res = check(dev, seconds=0.05, force_n=0.5, ramp_s=0.02, rate_hz=1000.0)
    assert res.reads == 50 + 40 and res.sequence_gaps == 0 and res.force_limit_n == 0.1
    assert res.force_commanded_max_n == pytest.approx(0.1) and res.force_applied_max_n == pytest.approx(0.1)
    assert res.moved_under_force_m > 0 and res.position_first_m == 0.0  # pushed along +x, from rest
    assert fake.writes[-1][1] == 0.0 and fake.closed


def test_device_check_of_a_missing_sdk_or_a_bad_option_is_one_line_and_exit_2(capsys):
    for argv, said in (
        (["device", "check", "fake", "--option", "nope=1"], "options: unknown 'nope'"),
        (["device", "check", "forcedimension"], "pip install 'haptic-coop[forcedimension]'"),
    ):
        assert cli_main(argv) == 2
        err = capsys.readouterr().err
        assert err.strip().count("\n") == 0 and said in err, err


def test_a_simulation_replaying_a_simulations_device_is_that_simulation(tmp_path):
    import haptic_coop as hc

    first = hc.simulate(config("three_users_avg.yaml", "duration_s=0.5"), out=tmp_path / "a", plots=False)
    sets = [f"users[1].device={{driver: replay, source: {tmp_path / 'a'}}}", "users[1].force_n=null"]
    again = hc.simulate(config("three_users_avg.yaml", "duration_s=0.5", *sets))  # a resolved config, validated again
    copies = [f"x_copy_{i}_m" for i in range(3)]
    assert all(np.array_equal(again.trace[c], first.trace[c]) for c in copies)
    with pytest.raises(ConfigError, match=r"users\[1\]\.device\.driver: 'fake' is read from a device"):
        hc.simulate(config("three_users_avg.yaml", "users[1].device={driver: fake}", "users[1].force_n=null"))


def test_the_human_force_a_recorded_motion_implies_is_the_models_own(tmp_path, capsys):
    """A model device's recorded motion gives back the F_h that moved it (a sine push, a hand), to
    rounding; played as a csv force profile it drives the copies as the original did."""
    sets = ["duration_s=0.5", "users[0].force={kind: sine, amplitude_n: 3, frequency_hz: 2}", "users[0].force_n=null"]
    sets += [
        "users[2].hand={stiffness: 200, damping: 5, target: {kind: constant, position_m: 0.1}}",
        "users[2].force_n=null",
    ]
    cfg = config("three_users_avg.yaml", *sets)
    trace = simulate(cfg)
    for user in (0, 2):
        t, f_h = estimated_human_force(cfg, trace, user)
        assert np.allclose(f_h, trace.f_human[1:, user], rtol=0, atol=1e-9) and t[1] == 0.001
    import haptic_coop as hc

    hc.simulate(cfg, out=tmp_path / "a", plots=False)
    assert cli_main(["device", "force", str(tmp_path / "a"), "--user", "0", "--out", str(tmp_path / "f.csv")]) == 0
    played = config("three_users_avg.yaml", *sets, f"users[0].force={{kind: csv, path: {tmp_path / 'f.csv'}}}")
    assert np.allclose(simulate(played).x_copy, trace.x_copy, rtol=0, atol=1e-12)


def test_a_figure_says_which_devices_were_read():
    """A read device is the run's input, not the model's device: the figures' title names it."""
    model = config("three_users_avg.yaml")
    read = config("three_users_avg.yaml", "users[2].device={driver: fake}", "users[2].force_n=null")
    assert run_title(model, "realtime").endswith("T_d = 1 ms")
    assert run_title(read, "realtime") == run_title(model, "realtime") + ", user 2's device read (fake)"
