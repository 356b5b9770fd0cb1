"""Scenarios with real peer processes: every force kind, a hand, users joining and leaving.

Lockstep runs equal the reference bit for bit; a realtime run replays exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from _runhelp import assert_no_peer_left

from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.engine.run import execute

pytestmark = pytest.mark.processes


def scenario(tmp_path, users: list[str], *top: str) -> dict:
    (tmp_path / "push.csv").write_text("t,f\n0,0\n0.2,6\n0.45,-2\n0.9,1\n")
    path = tmp_path / "scenario.yaml"
    path.write_text("\n".join(["duration_s: 1.0", *top, "users:", *(f"  - {u}" for u in users)]) + "\n")
    return resolved(load(path))


SINE = "{kind: sine, offset_n: 0.5, amplitude_n: 3, frequency_hz: 4, phase_deg: 30}"
CHIRP = "{kind: chirp, amplitude_n: 2, f0_hz: 1, f1_hz: 15, duration_s: 0.8}"
TABLE_TARGET = "{kind: table, t_s: [0, 0.3, 0.6], position_m: [0, 0.04, -0.02]}"
STEP = "{kind: step, at_s: 0.4, before_n: 2, after_n: -4}"
RAMP = "{kind: ramp, start_s: 0.1, end_s: 0.7, from_n: 0, to_n: 5}"
CSV = "{kind: csv, path: push.csv, time_column: t, force_column: f}"
TABLE = "{kind: table, t_s: [0, 0.5, 0.9], force_n: [1, -3, 0]}"
SINE_TARGET = "{kind: sine, amplitude_m: 0.03, frequency_hz: 2}"


def check_lockstep(cfg):
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None, s["error"]
    assert s["steps"] == 1000 and s["exit_status"] == 0
    assert s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0
    assert s["used_step_differences"] == 0
    ref = simulate(cfg)
    for name in ("x_device", "x_copy", "v_copy", "f_coupling", "f_coordination", "f_human"):
        assert np.array_equal(getattr(res.trace, name), getattr(ref, name), equal_nan=True), name
    assert np.array_equal(res.trace.used_step, ref.used_step) and np.array_equal(res.trace.live, ref.live)
    assert_no_peer_left(s)
    return res


def test_lockstep_sine_chirp_and_a_hand_following_a_table(tmp_path):
    cfg = scenario(
        tmp_path,
        [
            f"{{force: {SINE}, x0_m: -0.1}}",
            f"{{force: {CHIRP}, x0_m: 0.1}}",
            f"{{hand: {{stiffness: 250, damping: 4, target: {TABLE_TARGET}}}}}",
        ],
        "clock: lockstep",
        "network: {delay_ms: 2}",
    )
    res = check_lockstep(cfg)
    assert np.ptp(res.trace.f_human[1:, 0]) > 5.0 and np.ptp(res.trace.f_human[1:, 2]) > 1.0


def test_lockstep_step_ramp_csv_with_a_late_joiner_and_a_leaver(tmp_path):
    cfg = scenario(
        tmp_path,
        [
            f"{{force: {STEP}, x0_m: -0.1, leave_s: 0.7}}",
            f"{{force: {RAMP}, x0_m: 0.1}}",
            f"{{force: {CSV}, join_s: 0.3}}",
        ],
        "clock: lockstep",
        "network: {delay_ms: 1, jitter_ms: 1, loss: 5, seed: 4}",
    )
    res = check_lockstep(cfg)
    live = res.trace.live
    assert not live[299, 2] and live[300, 2] and live[700, 0] and not live[701, 0]
    events = [(e["user"], e["what"], e["step"]) for e in res.summary["membership"]["events"]]
    assert events == [(2, "join", 300), (0, "leave", 700)]
    assert [p["live"] for p in res.summary["membership"]["phases"]] == [[0, 1], [0, 1, 2], [1, 2]]
    assert res.summary["positions_final_m"][0] is None and res.summary["positions_final_m"][2] is not None


def test_realtime_replays_exactly(tmp_path):
    cfg = scenario(
        tmp_path,
        [
            f"{{force: {TABLE}, x0_m: -0.1, leave_s: 0.8}}",
            f"{{hand: {{stiffness: 200, damping: 3, target: {SINE_TARGET}}}}}",
            "{force_n: 2, join_s: 0.25}",
        ],
        "clock: realtime",
    )
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None, s["error"]
    assert s["steps"] == 1000 and s["replay_max_error_m"] == 0.0
    assert s["stable"] is True
    assert_no_peer_left(s)
