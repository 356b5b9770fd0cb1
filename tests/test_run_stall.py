"""Pauses, stragglers and stalls, with real peer processes (SIGSTOP / SIGCONT).

* A straggler (a peer stopped 1.5 s, twice, in a lockstep run) is named, and the run is
  still the reference's: waiting is not a wrong result.
* A peer stopped for good is told apart from a dead one: declared stalled after STALL_S
  (3 s here), with its process state as the cause, killed, and the others finish (exit 3).
* The orchestrator stopped for 12 s in a 30 s lockstep run (Zenoh's lease was 10 s): the
  peers ride it out, keep their results, and the run is complete and exact (slow: ~30 s).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from _runhelp import CONFIGS, assert_no_peer_left, config, when_step

import haptic_coop.orchestrator.engine.run as run_mod
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.exit_status import ExitStatus

pytestmark = pytest.mark.processes

ROOT = os.path.dirname(CONFIGS)


def _stop_later(pid: int, plan: list[tuple[float, float | None]]) -> threading.Thread:
    """SIGSTOP ``pid`` after each delay, and SIGCONT it after each duration (None: never)."""

    def run() -> None:
        for delay, held in plan:
            time.sleep(delay)
            os.kill(pid, signal.SIGSTOP)
            if held is None:
                return
            time.sleep(held)
            os.kill(pid, signal.SIGCONT)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_a_straggler_is_named_and_the_result_is_still_exact():
    cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=6.0")
    res = run_mod.execute(cfg, on_started=lambda g, p: _stop_later(g.peers[1].pid, [(0.3, 1.5), (0.3, 1.5)]))
    s = res.summary
    assert s["exit_status"] == ExitStatus.OK, s["error"]
    assert s["stragglers"] == [1], [p["waited_for_share"] for p in s["peers"]]
    shares = [p["waited_for_share"] for p in s["peers"]]
    # (the next in the chain is waited for too, about half as long: verdict.STRAGGLER_RATIO)
    assert shares[1] > 0.3 and shares[1] == max(shares), shares
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert_no_peer_left(s)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_stalled_peer_is_told_from_a_dead_one(clock, monkeypatch):
    monkeypatch.setattr(run_mod, "STALL_S", 3.0)
    # lockstep runs ~5 000 steps/s: 10 000 of them, so that the stop lands mid-run on a loaded machine too
    steps = 10_000 if clock == "lockstep" else 5_000
    cfg = config("three_users_avg.yaml", f"clock={clock}", f"duration_s={steps / 1000}")

    def stop(group, plane) -> None:  # at its step 500, not after a time
        when_step(plane, 1, 500, lambda: os.kill(group.peers[1].pid, signal.SIGSTOP))

    res = run_mod.execute(cfg, on_started=stop)
    s = res.summary
    assert s["exit_status"] == ExitStatus.PEER_FAILED and s["failed_peers"] == [1], s["error"]
    p = s["peers"][1]
    assert p["stalled"] is True and p["exit"] == -signal.SIGKILL
    assert p["exit_how"].startswith("stalled: no status for 3 s, its process is stopped (SIGSTOP"), p["exit_how"]
    assert "killed by the orchestrator" in p["exit_how"] and "killed by SIGKILL" not in p["exit_how"]
    assert [q["steps"] for i, q in enumerate(s["peers"]) if i != 1] == [steps, steps]  # the others finished
    assert_no_peer_left(s)


def test_a_realtime_peer_stopped_near_the_end_is_stalled_not_a_run_not_done(monkeypatch):
    """Issue 24's campaign: a realtime peer stopped ≥ 20 s gave exit 1 ("not done N s after the start",
    nobody failed) because the run's deadline (its end + 15 s) came before the stall timer (20 s).
    The same ratio, shortened: the stall must be declared first."""
    monkeypatch.setattr(run_mod, "STALL_S", 3.0)
    monkeypatch.setattr(run_mod, "REALTIME_GRACE_S", 1.0)
    monkeypatch.setattr(run_mod, "STALL_MARGIN_S", 2.0)
    cfg = config("three_users_avg.yaml", "clock=realtime", "duration_s=3")

    def stop(group, plane) -> None:  # silent from 2.5 s: stalled at 5.5 s, after the end + 1 s
        when_step(plane, 1, 2500, lambda: os.kill(group.peers[1].pid, signal.SIGSTOP))

    s = run_mod.execute(cfg, on_started=stop).summary
    assert s["exit_status"] == ExitStatus.PEER_FAILED and s["failed_peers"] == [1], s["error"]
    assert s["peers"][1]["stalled"] is True and "not done" not in (s["error"] or "")
    assert_no_peer_left(s)


def test_an_interrupt_during_the_collect_still_ends_the_run_as_interrupted(monkeypatch):
    """Issue 24's campaign: a SIGINT while the traces were being collected was held (so that the
    collect is not cut short) and then forgotten: exit 0, interrupted false."""
    from haptic_coop.orchestrator.engine import launch

    collect = run_mod.Run.collect

    def collect_then_ctrl_c(self) -> None:
        collect(self)
        launch.interrupt_handler(signal.SIGINT, None)  # inside the held clean-up, as the signal lands

    monkeypatch.setattr(run_mod.Run, "collect", collect_then_ctrl_c)
    s = run_mod.execute(config("three_users_avg.yaml", "clock=lockstep", "duration_s=0.3")).summary
    assert s["interrupted"] is True and s["exit_status"] == ExitStatus.INTERRUPTED
    assert s["steps"] == 300  # nothing was lost: the collect ran to its end
    assert_no_peer_left(s)


@pytest.mark.parametrize("where", ["kill", "result"])
def test_an_interrupt_after_the_collect_costs_nothing_collected(monkeypatch, where):
    """The campaign's seed 67 (a peer killed, then SIGINT as the run ended): a signal while the peers
    were being stopped or the summary made escaped the run, and the command wrote nothing."""
    from haptic_coop.orchestrator.engine import launch

    target = {"kill": (launch.PeerGroup, "kill"), "result": (run_mod.Run, "result")}[where]
    original, fired = getattr(*target), []

    def then_ctrl_c(self, *args, **kwargs):
        if not fired:
            fired.append(1)
            launch.interrupt_handler(signal.SIGINT, None)  # as the signal lands there
        return original(self, *args, **kwargs)

    monkeypatch.setattr(*target, then_ctrl_c)
    s = run_mod.execute(config("three_users_avg.yaml", "clock=lockstep", "duration_s=0.3")).summary
    assert fired and s["interrupted"] is True and s["exit_status"] == ExitStatus.INTERRUPTED
    assert s["steps"] == 300 and all(p["steps"] == 300 for p in s["peers"])  # every row was kept
    assert_no_peer_left(s)


def _pause_the_orchestrator(tmp_path, pause_s: float, duration_s: float, *sets: str) -> dict:
    """A lockstep CLI run whose orchestrator is stopped for ``pause_s`` once its peers run; its summary."""
    out = tmp_path / "run"
    argv = [
        sys.executable,
        "-m",
        "haptic_coop.orchestrator",
        "run",
        f"{CONFIGS}/three_users_avg.yaml",
        "--clock",
        "lockstep",
    ]
    argv += ["--set", f"duration_s={duration_s}", "--out", str(out), "--no-plots", "--json"]
    for item in sets:
        argv += ["--set", item]
    orch = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    log = out / "logs" / "peer-2.log"
    deadline = time.monotonic() + 60
    while not (log.exists() and b": running" in log.read_bytes()):
        assert time.monotonic() < deadline and orch.poll() is None, "the run did not start"
        time.sleep(0.05)
    time.sleep(0.5)
    orch.send_signal(signal.SIGSTOP)
    time.sleep(pause_s)
    orch.send_signal(signal.SIGCONT)
    stdout, err = orch.communicate(timeout=120)
    assert orch.returncode == ExitStatus.OK, err.decode()[-2000:]
    s = json.loads(stdout)
    steps = int(duration_s * 1000)
    assert s["steps"] == steps and [p["steps"] for p in s["peers"]] == [steps] * 3
    assert s["reference_max_error_m"] == 0.0 and s["verdict"]["ok"] is True
    assert len(s["orchestrator_pauses_s"]) == 1 and pause_s - 0.5 < s["orchestrator_pauses_s"][0] < pause_s + 2
    assert [p["exit"] for p in s["peers"]] == [0, 0, 0]
    cfg = config("three_users_avg.yaml", "clock=lockstep", f"duration_s={duration_s}", *sets)
    assert np.array_equal(np.load(out / "trace.npz")["x_copy"], simulate(cfg).x_copy)
    assert_no_peer_left(s)
    return s


def test_peers_wait_for_an_orchestrator_that_comes_back(tmp_path):
    """A pause longer than the lease (2 s here): every link to the orchestrator is lost, its
    token goes; the peers go on, keep their results, and serve them once it is back."""
    # 20 000 steps: the peers still run when the lease has run out (~2.5 s into the pause), at any speed
    s = _pause_the_orchestrator(tmp_path, 5.0, 20.0, 'zenoh.options={"transport.link.tx.lease": 2000}')
    # (counted until each peer packed its result, which may be before the orchestrator came back)
    assert all(p["orchestrator_absent_s"] > 0.0 for p in s["peers"]), [p["orchestrator_absent_s"] for p in s["peers"]]
