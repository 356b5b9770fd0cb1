"""Sweep executors (orchestrator.engine.executors): local worker processes give the rows of this
process, bit for bit and in grid order, whichever way they start; a point that fails, or kills its
worker, costs no other point; Ctrl-C stops the workers and what they started."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

import haptic_coop as hc
from haptic_coop.orchestrator.analysis import sweep as grid_sweep
from haptic_coop.orchestrator.config import resolved
from haptic_coop.orchestrator.engine import executors
from haptic_coop.orchestrator.engine.sweep import Point, evaluate_point

MASSES = [0.06, 0.08, 0.1, 0.12, 0.14, 0.16, 0.2]  # kg; unstable below 0.0758 (three_users_avg)
CONFIGS = [c for _, c in grid_sweep.grid(resolved(hc.load_config("three_users_avg")), [("svo.mass_kg", MASSES)])]


def _points(method: str, boundary: str | None = None) -> list[Point]:
    return [Point(i, c, method, boundary) for i, c in enumerate(CONFIGS)]


def _text(outcomes) -> str:
    """The outcomes as JSON text: NaN and inf compare equal to themselves, every float to its last bit."""
    return json.dumps([(o.index, o.row, o.error) for o in outcomes])


@pytest.fixture(params=["fork", "forkserver"])
def start(request, monkeypatch):
    """Local workers started either way the executor chooses from (module docstring)."""
    ctx = multiprocessing.get_context(request.param)
    if request.param == "forkserver":
        ctx.set_forkserver_preload([executors.__name__])
    monkeypatch.setattr(executors, "_context", lambda: ctx)
    return request.param


@pytest.mark.parametrize("method, boundary", [("eigen", "svo.mass_kg"), ("simulate", None)])
def test_workers_give_this_processes_rows(start, method, boundary):
    serial = executors.run_points(_points(method, boundary), jobs=1)
    assert [o.index for o in serial] == list(range(len(CONFIGS))) and all(o.error is None for o in serial)
    assert _text(executors.run_points(_points(method, boundary), jobs=2)) == _text(serial)
    assert serial[0].row["stable"] is False and serial[-1].row["stable"] is True  # 0.06 kg < 0.0758 < 0.2 kg


def test_a_failing_point_costs_no_other(start):
    points = _points("eigen")
    points[2] = Point(2, CONFIGS[2], "exact")  # an unknown method: evaluate_point raises ConfigError
    out = executors.run_points(points, jobs=2)
    assert out[2].row is None and out[2].error.startswith("ConfigError: --method: must be one of")
    assert [o.row for i, o in enumerate(out) if i != 2] == [evaluate_point(p) for i, p in enumerate(points) if i != 2]


def _dies_once(marker: Path):
    def evaluate(point):
        if point.index == 3 and not marker.exists():
            marker.write_text("died")
            os._exit(9)
        return evaluate_point(point)

    return evaluate


def _always_dies(point):
    if point.index == 3:
        os._exit(9)
    return evaluate_point(point)


def test_a_worker_that_dies_costs_its_points_nothing(monkeypatch, tmp_path):
    monkeypatch.setattr(executors, "_context", lambda: multiprocessing.get_context("fork"))  # inherits the patch
    serial = executors.run_points(_points("eigen"), jobs=1)
    monkeypatch.setattr(executors, "evaluate_point", _dies_once(tmp_path / "marker"))
    out = executors.run_points(_points("eigen"), jobs=2)
    assert (tmp_path / "marker").exists() and _text(out) == _text(serial)


def test_a_point_that_kills_every_worker_is_reported_alone(monkeypatch):
    monkeypatch.setattr(executors, "_context", lambda: multiprocessing.get_context("fork"))
    serial = executors.run_points(_points("eigen"), jobs=1)
    monkeypatch.setattr(executors, "evaluate_point", _always_dies)
    out = executors.run_points(_points("eigen"), jobs=2)
    assert out[3].row is None and "worker process died" in out[3].error
    assert _text([o for o in out if o.index != 3]) == _text([o for o in serial if o.index != 3])


def test_jobs_must_be_a_whole_number(cli):
    for bad in ("0", "-2", "two"):
        proc = cli("sweep", "three_users_avg.yaml", "--vary", "svo.mass_kg=0.1,0.2", "--jobs", bad)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert f"argument --jobs: must be a whole number >= 1, got '{bad}'" in proc.stderr


def _session(pid: int) -> list[psutil.Process]:
    """Every process in session ``pid`` (the CLI's, started with start_new_session), zombies aside."""
    left = []
    for p in psutil.process_iter(["pid", "status"]):
        try:
            if os.getsid(p.pid) == pid and p.info["status"] != psutil.STATUS_ZOMBIE:
                left.append(p)
        except (ProcessLookupError, PermissionError):
            pass
    return left


@pytest.mark.processes
@pytest.mark.parametrize("method", ["simulate", "lockstep"])
def test_ctrl_c_stops_the_workers_and_keeps_the_points_done(tmp_path, method):
    """SIGINT to the CLI's process group, as a terminal's Ctrl-C: exit 130, sweep.json with the points
    done and ``interrupted``, no worker or peer left in its session."""
    out = tmp_path / "sweep"
    duration = "2" if method == "lockstep" else "200"  # each point ~1-2 s: the Ctrl-C lands mid-sweep
    argv = [sys.executable, "-m", "haptic_coop.orchestrator", "sweep", "scaling.yaml", "--method", method]
    argv += ["--vary", "svo.mass_kg=0.2:0.9:0.1", "--set", "users={count: 2}", "--set", f"duration_s={duration}"]
    argv += ["--jobs", "2", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(argv, start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(_session(proc.pid)) < 3 + (2 if method == "lockstep" else 0):
            time.sleep(0.05)  # the CLI, its two workers (and, lockstep, their peers) are up
        time.sleep(1.5)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted after" in err and "Traceback" not in err, err
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["interrupted"] is True and summary["n_points"] == 8 and len(summary["rows"]) < 8
    time.sleep(0.5)
    assert not _session(proc.pid), [p.cmdline() for p in _session(proc.pid)]
