"""The verdict, the stragglers, the peers' error lines and the atomic result files, without processes.

Each problem kind is produced by the one fact it names (and only that fact); a full disk
under write_outputs leaves no half file, saves what it can in the fallback folder and
turns the exit status into WRITE_FAILED.
"""

from __future__ import annotations

import errno
import json
from types import SimpleNamespace

import numpy as np
import pytest

from haptic_coop.orchestrator.engine.collect import PeerResult
from haptic_coop.orchestrator.engine.logs import error_line
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.orchestrator.report import run_files, verdict

DIGEST = "d" * 32
N_STEPS = 100


def _result(i, steps=N_STEPS, rows=None, **stats):
    st = {"steps": steps, "config_digest": DIGEST, "gone": [], "wall_s": 1.0, "blocked_s": [0.1, 0.1, 0.1]}
    st.update(stats)
    return PeerResult(i, st, [], {}, {"x_copy": np.zeros(rows if rows is not None else steps + 1)})


def _summary(clock="lockstep", ref=0.0, replay=0.0, failed=()):
    return {
        "clock": clock,
        "n_steps_planned": N_STEPS,
        "steps": N_STEPS,
        "failed_peers": list(failed),
        "reference_max_error_m": ref,
        "replay_max_error_m": replay,
    }


def _kinds(summary, results, failed=None, **kw):
    return [p["kind"] for p in verdict.problems(summary, results, digest=DIGEST, failed=failed or {}, **kw)]


def test_a_clean_run_has_no_problem():
    assert _kinds(_summary(), [_result(i) for i in range(3)]) == []
    assert _kinds(_summary("realtime", ref=1e-4), [_result(i) for i in range(3)]) == []  # late messages: fine


@pytest.mark.parametrize(
    "summary,results,kind",
    [
        (_summary(ref=6.8e-16), None, "reference_mismatch"),
        (_summary(ref=None), None, "reference_mismatch"),
        (_summary("realtime", replay=3.3e-3), None, "replay_mismatch"),
        (_summary(), [_result(0), _result(1, steps=70), _result(2)], "steps_missing"),  # a forged "done"
        (_summary(), [_result(0), _result(1, config_digest="e" * 32), _result(2)], "digest_mismatch"),
        (_summary(), [_result(0, gone=[1]), _result(1), _result(2)], "dropped_live_peer"),  # a forged ctl/gone
        (_summary(), [_result(0), _result(1, from_rows_only=True), _result(2)], "no_trace"),
        (_summary(), [_result(0), _result(1, rows=N_STEPS - 10), _result(2)], "steps_missing"),  # rows cut short
    ],
)
def test_each_problem_is_named(summary, results, kind):
    assert _kinds(summary, results or [_result(i) for i in range(3)]) == [kind]


def test_admissions_are_problems():
    refused = [{"index": 2, "pid": 5, "host": "h", "reason": "index 2 is taken by pid 4"}]
    intruders = [{"index": 1, "zid": "a" * 32, "expected_zid": "b" * 32}]
    found = verdict.problems(
        _summary(), [_result(i) for i in range(3)], digest=DIGEST, failed={}, refused=refused, intruders=intruders
    )
    assert [p["kind"] for p in found] == ["refused", "intruder"]
    assert "taken by pid 4" in found[0]["detail"] and "trace/1" in found[1]["detail"]


def test_a_failed_peer_is_not_a_verdict_problem():
    """A peer that died is PEER_FAILED, not a wrong result: its own steps and the model are not held against it."""
    results = [_result(0, gone=[1]), _result(1, steps=30), _result(2, gone=[1])]
    assert _kinds(_summary(ref=None, failed=[1]), results, failed={1: {}}) == []


def test_stragglers_are_the_ones_everybody_waited_for():
    wall = 10.0
    results = [
        _result(0, wall_s=wall, blocked_s=[0.0, 4.0, 0.5]),
        _result(1, wall_s=wall, blocked_s=[0.4, 0.0, 0.5]),
        _result(2, wall_s=wall, blocked_s=[0.5, 4.2, 0.0]),
    ]
    shares = verdict.waited_shares(results, 3)
    assert shares == pytest.approx([0.045, 0.41, 0.05])
    assert verdict.stragglers(shares) == [1]
    even = verdict.waited_shares([_result(i, blocked_s=[0.45] * 3) for i in range(3)], 3)
    assert verdict.stragglers(even) == []  # everybody waits for everybody: nobody is named
    assert verdict.waited_shares([_result(i, blocked_s=[]) for i in range(3)], 3) == [None] * 3  # realtime


def test_the_peers_own_error_line_is_quoted_not_zenohs_log():
    lines = [
        "2026-12-14T19:55:23.105190Z ERROR net-0 ThreadId(04) zenoh_transport::unicast: Received a close message",
        "peer 2: error: RuntimeError: cannot reach the orchestrator",
        "2026-12-14T19:55:24.1Z  WARN net-1 ThreadId(05) zenoh::net::runtime: gossip",
    ]
    assert error_line(lines, 2) == "peer 2: error: RuntimeError: cannot reach the orchestrator"
    assert error_line(lines[::2] + ["Traceback (most recent call last):", "KeyError: 'x'"], 2).endswith("KeyError: 'x'")
    assert error_line(lines[::2], 2) == ""


def _res(steps=20):
    from haptic_coop.orchestrator.analysis.reference import Trace

    rows, n = steps + 1, 3
    trace = Trace(
        t_s=np.arange(rows) / 1000.0,
        used_step=np.full((rows, n, n), -1),
        **{
            k: np.zeros((rows, n))
            for k in ("x_device", "v_device", "x_copy", "v_copy", "f_coupling", "f_coordination", "f_human")
        },
    )
    summary = {"exit_status": 0, "config": {"name": "t"}, "clock": "lockstep", "n_users": n}
    return SimpleNamespace(summary=summary, trace=trace, results=[])


def test_a_full_disk_leaves_no_half_file_and_saves_elsewhere(tmp_path, monkeypatch):
    out, fallback = tmp_path / "out", tmp_path / "fallback"
    real = run_files.write_csv

    def full(path, trace):
        if path.parent == out:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, trace)

    monkeypatch.setattr(run_files, "write_csv", full)
    res = _res()
    w = run_files.write_outputs(out, res, plots=False, fallback=fallback)
    assert not w.ok and w.failed == {"trace.csv": "No space left on device"}
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trace.npz"]  # no temporary left behind
    assert [p.name for p in w.rescued] == ["trace.csv"] and (fallback / "trace.csv").stat().st_size > 0
    s = json.loads((out / "summary.json").read_text())
    assert s["exit_status"] == res.summary["exit_status"] == ExitStatus.WRITE_FAILED
    assert s["write_error"]["failed"] == {"trace.csv": "No space left on device"}
    line = w.line()
    assert "could not write trace.csv in" in line and f"saved instead in {fallback}: trace.csv" in line
    assert "\n" not in line


def test_when_nothing_can_be_written_the_line_says_so(tmp_path, monkeypatch):
    def full(path, write):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(run_files, "write_atomic", full)
    monkeypatch.setattr(run_files, "write_text_atomic", lambda p, t: full(p, None))
    monkeypatch.setattr(run_files, "write_npz", full)
    monkeypatch.setattr(run_files, "write_csv", full)
    res = _res()
    res.summary["exit_status"] = int(ExitStatus.INVALID_RESULT)
    w = run_files.write_outputs(tmp_path / "out", res, plots=False, fallback=tmp_path / "fb")
    assert set(w.failed) == {"trace.npz", "trace.csv", "summary.json"} and not w.rescued
    assert "not saved anywhere: trace.npz, trace.csv, summary.json (the summary is printed with --json)" in w.line()
    assert res.summary["exit_status"] == ExitStatus.WRITE_FAILED and res.summary["write_error"]["saved"] == []


def test_a_spool_that_fills_up_mid_frame_publishes_that_frame(tmp_path, monkeypatch):
    """A full disk can take part of a frame without raising (a short write): that frame must
    still reach the orchestrator, by the publisher, and so must every later one."""
    import os

    from haptic_coop.peer.process.recorder import RowSink

    sent: list[bytes] = []
    sink = RowSink(str(tmp_path / "peer-0.rows"), sent.append)
    sink.write(b"first")
    real = os.write
    monkeypatch.setattr(os, "write", lambda fd, data: real(fd, data[:3]))  # the disk takes 3 bytes only
    sink.write(b"second")
    monkeypatch.setattr(os, "write", real)
    sink.write(b"third")
    assert sent == [b"second", b"third"] and "short write" in sink.spool_error
    assert (tmp_path / "peer-0.rows").read_bytes() == b"firstsec"  # the cut frame is the last: the reader drops it


def test_a_full_disk_does_not_hide_what_else_went_wrong():
    """Issue 24's campaign: with a full disk the one error line spoke only of unwritable files,
    though rows were lost too (exit 6 replaces 5): the verdict's problems get a line of their own."""
    from types import SimpleNamespace

    from haptic_coop.orchestrator.cli.run import write_error_lines

    written = SimpleNamespace(ok=False, line=lambda: "could not write trace.csv in /out (No space left on device)")
    lost = {"kind": "steps_missing", "peer": 0, "detail": "peer 0 ran 208 of 6000 planned steps"}
    lines = write_error_lines({"verdict": {"problems": [lost]}}, written)
    assert lines == [
        "orchestrator run: error: could not write trace.csv in /out (No space left on device)",
        "orchestrator run: and the result cannot be trusted: peer 0 ran 208 of 6000 planned steps",
    ]
    assert write_error_lines({"verdict": {"problems": []}}, written)[1:] == []
    assert write_error_lines({}, SimpleNamespace(ok=True)) == []
