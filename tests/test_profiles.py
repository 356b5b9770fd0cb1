"""Force and target profiles: each kind against its formula, the update's time, the table's moving index."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic_coop.orchestrator.config import ConfigError, load, resolved, validate
from haptic_coop.peer.model.profiles import FORCE, TARGET, Table, first_update_at, profile, update_time

RATE = 1000.0
K = np.arange(1, 3001)
T = (K - 1) / RATE  # update k starts at (k - 1) / rate_hz


def values(spec, quantity=FORCE, rate=RATE):
    p = profile(spec, quantity, rate)
    return np.array([p.value(int(k)) for k in K])


def test_the_update_time_is_its_start():
    assert update_time(1, RATE) == 0.0 and update_time(501, RATE) == 0.5
    # a decimal time is hit exactly: the first update at or after 0.3 s starts at 0.3 s
    assert first_update_at(0.3, RATE) == 301 and update_time(301, RATE) == 0.3
    assert first_update_at(0.3005, RATE) == 302 and first_update_at(0.0, RATE) == 1
    for t in (0.1, 0.7, 1.3, 2.9, 0.123456):
        k = first_update_at(t, 3000.0)
        assert update_time(k, 3000.0) >= t > update_time(k - 1, 3000.0)


def test_constant_and_step():
    assert np.all(values({"kind": "constant", "force_n": -2.5}) == -2.5)
    v = values({"kind": "step", "at_s": 0.25, "before_n": 1.0, "after_n": 4.0})
    assert np.array_equal(v, np.where(T < 0.25, 1.0, 4.0)) and v[250] == 4.0 and v[249] == 1.0


def test_ramp():
    v = values({"kind": "ramp", "start_s": 0.5, "end_s": 1.5, "from_n": -1.0, "to_n": 3.0})
    assert np.allclose(v, np.interp(T, [0.5, 1.5], [-1.0, 3.0]), rtol=0, atol=1e-12)
    assert v[0] == -1.0 and v[-1] == 3.0


def test_sine_and_its_phase():
    v = values({"kind": "sine", "offset_n": 0.5, "amplitude_n": 2.0, "frequency_hz": 3.0, "phase_deg": 90.0})
    assert np.allclose(v, 0.5 + 2.0 * np.cos(2 * np.pi * 3.0 * T), rtol=0, atol=1e-12)
    assert v[0] == 2.5


def test_chirp_sweeps_and_goes_on_at_f1():
    spec = {"kind": "chirp", "offset_n": 0.0, "amplitude_n": 1.0, "f0_hz": 1.0, "f1_hz": 11.0, "duration_s": 2.0}
    v = values(spec)
    phase = np.where(
        T <= 2.0, 2 * np.pi * (T + 2.5 * T**2), 2 * np.pi * (2.0 + 2.5 * 4.0) + 2 * np.pi * 11.0 * (T - 2.0)
    )
    assert np.allclose(v, np.sin(phase), rtol=0, atol=1e-9)
    # the instantaneous frequency: zero crossings get denser, 11 Hz after the sweep (22 crossings per s)
    late = np.sum(np.diff(np.sign(v[2200:3000])) != 0) / 0.8
    assert late == pytest.approx(22, abs=1.5)


def test_table_interpolates_and_holds_outside():
    spec = {"kind": "table", "t_s": [0.2, 0.5, 0.6, 2.0], "force_n": [1.0, -2.0, 4.0, 0.0]}
    v = values(spec)
    assert np.allclose(v, np.interp(T, spec["t_s"], spec["force_n"]), rtol=0, atol=1e-12)
    assert v[0] == 1.0 and v[-1] == 0.0 and v[500] == -2.0 and v[600] == 4.0  # held before, at points, after


def test_a_target_uses_metre_fields():
    v = values({"kind": "step", "at_s": 1.0, "before_m": 0.0, "after_m": 0.05}, TARGET)
    assert v[999] == 0.0 and v[1000] == 0.05
    with pytest.raises(KeyError):
        values({"kind": "step", "at_s": 1.0, "before_n": 0.0, "after_n": 0.05}, TARGET)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(1, 2500), min_size=1, max_size=40))
def test_the_table_value_never_depends_on_the_call_order(ks):
    """The moving segment index is a speed-up only: any order of calls gives each k its own value."""
    times = [0.0, 0.1, 0.35, 0.36, 1.2, 2.0]
    vals = [0.0, 5.0, -1.0, 2.0, 2.0, -3.0]
    moving = Table(RATE, times, vals)
    for k in ks:
        assert moving.value(k) == Table(RATE, times, vals).value(k)


def test_settles_at():
    assert profile({"kind": "ramp", "start_s": 0, "end_s": 0.5, "from_n": 0, "to_n": 1}, FORCE, RATE).settles_at == 501
    assert (
        profile(
            {"kind": "sine", "amplitude_n": 1, "frequency_hz": 1, "offset_n": 0, "phase_deg": 0}, FORCE, RATE
        ).settles_at
        is None
    )


# ---------------------------------------------------------------- csv files through the loader


def write(path, text):
    path.write_text(text)
    return path


def test_csv_path_is_relative_to_the_config_and_the_samples_travel(tmp_path, monkeypatch):
    folder = tmp_path / "experiment"
    folder.mkdir()
    write(folder / "force.csv", "t, f , other\n0, 1.5, x\n0.5, -2, y\n")
    cfg_path = write(
        folder / "c.yaml",
        "users:\n  - {force: {kind: csv, path: force.csv, time_column: t, force_column: f}}\n  - {force_n: 1}\n",
    )
    monkeypatch.chdir(tmp_path)  # not the config's folder
    cfg = resolved(load(cfg_path))
    spec = cfg["users"][0]["force"]
    assert spec["path"] == str((folder / "force.csv").resolve())
    assert spec["t_s"] == [0.0, 0.5] and spec["force_n"] == [1.5, -2.0]
    again = resolved(validate(json.loads(json.dumps(cfg))))  # as a peer gets it: no file needed
    (folder / "force.csv").unlink()
    assert resolved(validate(json.loads(json.dumps(again))))["users"][0]["force"] == spec
    p = profile(spec, FORCE, RATE)
    assert p.value(1) == 1.5 and p.value(251) == pytest.approx(-0.25) and p.value(2000) == -2.0


@pytest.mark.parametrize(
    "text, columns, message",
    [
        (None, "", r"users\[0\]\.force\.path: no such file"),
        ("time,f\n0,1\n", "", r"users\[0\]\.force\.time_column: 't_s' is not a column .*columns: \['time', 'f'\]"),
        ("t_s,f\n0,1\n", "", r"users\[0\]\.force\.force_column: 'force_n' is not a column"),
        ("t_s,force_n\n0,1\n0.5,abc\n", "", r"line 3: force_n 'abc' is not a number"),
        ("t_s,force_n\n0,1\n0.5,2\n0.4,3\n", "", r"t_s must increase strictly"),
        ("t_s,force_n\n", "", r"has no data rows"),
        ("t_s,position_m\n0,1\n", "hand", r"users\[0\]\.hand\.target\.position_column: .position_m. is not a column"),
    ],
)
def test_csv_errors_name_the_key(tmp_path, text, columns, message):
    if text is not None:
        write(tmp_path / "f.csv", text)
    spec = "{kind: csv, path: f.csv}"
    user = f"{{hand: {{stiffness: 10, target: {spec}}}}}" if columns == "hand" else f"{{force: {spec}}}"
    cfg_path = write(tmp_path / "c.yaml", f"users:\n  - {user}\n  - {{force_n: 1}}\n")
    if columns == "hand":
        assert resolved(load(cfg_path))["users"][0]["hand"]["target"]["position_m"] == [1.0]
        write(tmp_path / "f.csv", "t_s,x\n0,1\n")
    with pytest.raises(ConfigError, match=message) as err:
        load(cfg_path)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "user, message",
    [
        (
            {"force": {"kind": "sine", "amplitude_n": 1, "frequency_hz": 0}},
            r"users\[0\]\.force\.frequency_hz: must be > 0",
        ),
        ({"force": {"kind": "table", "t_s": [], "force_n": []}}, r"users\[0\]\.force: t_s and force_n must have"),
        ({"force": {"kind": "step", "at_s": 1, "before_n": 0}}, r"users\[0\]\.force\.after_n: missing required key"),
        ({"force": {"kind": "constant", "force_n": 1, "x": 2}}, r"users\[0\]\.force\.x: unknown key"),
        (
            {"hand": {"stiffness": -1, "target": {"kind": "constant", "position_m": 0}}},
            r"hand\.stiffness: must be >= 0",
        ),
        ({"hand": {"stiffness": 1}}, r"users\[0\]\.hand\.target: missing required key"),
        ({"force_n": 1, "leave_s": 0}, r"users\[0\]\.leave_s: must be > 0"),
    ],
)
def test_profile_errors_name_the_key(user, message):
    with pytest.raises(ConfigError, match=message):
        validate({"users": [user, {"force_n": 1}, {"force_n": 1}]})


def test_profile_values_are_python_floats_of_the_config():
    """The reference and a peer both take the config's numbers through one JSON round trip: same bits."""
    spec = {"kind": "sine", "offset_n": 0.1, "amplitude_n": 1 / 3, "frequency_hz": math.pi, "phase_deg": 1e-3}
    cfg = resolved(validate({"users": [{"force": spec}, {"force_n": 1}]}))
    via_json = json.loads(json.dumps(cfg))["users"][0]["force"]
    a, b = profile(cfg["users"][0]["force"], FORCE, RATE), profile(via_json, FORCE, RATE)
    assert all(a.value(k) == b.value(k) for k in range(1, 5000, 7))
