"""Faults and bad input with real peer processes. Nothing hangs, nothing is lost,
nothing is left running.

* a peer killed (SIGKILL at a random-ish time) or failing in its loop: the survivors finish,
  summary.json marks it failed with its exit and last step, exit status 3, no process left;
* a peer that never starts (bad option, port taken, orchestrator unreachable): a clear error
  within 10 s naming it, non-zero exit, nothing left;
* SIGTERM to the orchestrator: every peer gone within 2 s, partial results written, 130;
* malformed configs through `orchestrator run`: exit 2, one line, nothing started.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest
from _runhelp import CONFIGS, assert_no_peer_left, config, wait_running

from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.orchestrator.exit_status import ExitStatus

pytestmark = pytest.mark.processes

ROOT = os.path.dirname(CONFIGS)


def _orchestrator(out, *extra, config_name="three_users_avg.yaml"):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orchestrator",
            "run",
            f"{CONFIGS}/{config_name}",
            "--out",
            str(out),
            "--no-plots",
            "--json",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )


def _peer_procs(orch: subprocess.Popen) -> dict[int, psutil.Process]:
    out = {}
    try:
        for c in psutil.Process(orch.pid).children(recursive=True):
            try:
                argv = c.cmdline()
            except psutil.Error:
                continue
            if "--run-id" in argv and "--index" in argv:
                out[int(argv[argv.index("--index") + 1])] = c
    except psutil.NoSuchProcess:
        pass
    return out


def _wait_running(orch, out, n=3, timeout=40.0) -> dict[int, psutil.Process]:
    """The peers of a CLI run, once they are stepping (their status says running)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        procs = _peer_procs(orch)
        if len(procs) == n and all(_stepping(out, i) for i in range(n)):
            return procs
        assert orch.poll() is None, orch.communicate()[1].decode()
        time.sleep(0.05)
    raise AssertionError("peers did not start running")


def _stepping(out, i) -> bool:
    log = out / "logs" / f"peer-{i}.log"
    return log.exists() and b": running" in log.read_bytes()


def _gone(pids, timeout=0.0) -> list[int]:
    """pids still alive (not zombies) after up to ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        alive = []
        for pid in pids:
            try:
                if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                    alive.append(pid)
            except psutil.NoSuchProcess:
                pass
        if not alive or time.monotonic() >= deadline:
            return alive
        time.sleep(0.02)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_sigkill_a_peer_survivors_finish(tmp_path, clock):
    rnd = random.Random()
    victim = rnd.randrange(3)
    out = tmp_path / "run"
    steps = 15000 if clock == "lockstep" else 3000  # lockstep: ≥ 3 s at up to 5 000 steps/s, past the kill
    orch = _orchestrator(out, "--clock", clock, "--set", f"duration_s={steps / 1000}")
    procs = _wait_running(orch, out)
    pids = [p.pid for p in procs.values()]
    time.sleep(rnd.uniform(0.1, 1.5))  # somewhere in the run
    t_kill = time.time_ns()
    os.kill(procs[victim].pid, signal.SIGKILL)
    _, err = orch.communicate(timeout=90)
    assert orch.returncode == ExitStatus.PEER_FAILED == 3, err.decode()[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["failed_peers"] == [victim]
    assert s["exit_status"] == 3 and not s["interrupted"]
    dead = s["peers"][victim]
    assert dead["failed"] is True and dead["exit"] == -signal.SIGKILL and "SIGKILL" in dead["exit_how"]
    assert 0 <= dead["steps_collected"] <= dead["last_step"] < steps
    assert (dead["detected_at_ns"] - t_kill) / 1e9 < 0.5  # noticed within 0.5 s
    assert f"peer {victim} failed at step" in s["error"]
    for p in s["peers"]:
        if p["index"] != victim:
            assert p["failed"] is False and p["steps"] == steps and p["exit"] == 0
    assert s["steps"] == steps and s["stable"] is True
    assert "failed" in s["reference_note"]
    # the survivors re-formed without it: each dropped it from one update (recorded), never coupled to it again
    (leave,) = s["leaves"]
    by = {int(r): f for r, f in leave["from_step_by_survivor"].items()}
    assert leave["peer"] == victim and sorted(by) == [i for i in range(3) if i != victim]
    # lockstep: after every state it did send; realtime: the update after the notice (a survivor
    # running late on a loaded machine can be there before the dead peer's last collected row)
    first = dead["steps_collected"] + 1 if clock == "lockstep" else 1
    assert all(first <= f <= steps for f in by.values()), (by, dead["steps_collected"])
    if len(set(by.values())) == 1:
        assert leave["from_step"] == next(iter(by.values()))
    tr = np.load(out / "trace.npz")
    for r, f in by.items():
        assert np.all(tr["used_step"][f:, r, victim] == -1)  # no ghost: nobody coupled to its frozen state
    if clock == "lockstep":
        # the survivors' trace is the reference with that leave, bit for bit
        assert s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0
        from haptic_coop.orchestrator.analysis.reference import simulate

        ref = simulate(s["config"], drops={(r, victim): f for r, f in by.items()})
        survivors = [i for i in range(3) if i != victim]
        assert np.array_equal(tr["x_copy"][:, survivors], ref.x_copy[:, survivors])
    # the traces of all peers: the dead one's up to what was collected, NaN after
    x = tr["x_copy"]
    assert x.shape == (steps + 1, 3)
    assert np.isfinite(x[: dead["steps_collected"] + 1, victim]).all()
    assert np.isnan(x[dead["steps_collected"] + 1 :, victim]).all()
    assert np.isfinite(np.delete(x, victim, axis=1)).all()
    # nothing left: the recorded pids and every process of the peers' groups
    assert _gone(pids + [p["pid"] for p in s["peers"] if p["pid"]]) == []
    assert_no_peer_left(s)


def test_exception_in_a_peer_loop(tmp_path):
    cfg = config("three_users_trad.yaml", "clock=lockstep", "duration_s=1.0")
    res = execute(cfg, log_dir=tmp_path / "logs", peer_args={2: ["--fault", "raise_at:400"]})
    s = res.summary
    assert s["exit_status"] == 3 and s["failed_peers"] == [2], s["error"]
    p = s["peers"][2]
    assert p["exit"] == 1 and "injected fault at step 400" in p["exit_how"]
    assert p["last_step"] == 399 and p["steps_collected"] == 399  # every row it made was collected
    assert [q["steps"] for q in s["peers"][:2]] == [1000, 1000]
    assert s["replay_max_error_m"] == 0.0 and s["reference_max_error_m"] == 0.0 and s["stable"] is True
    # it published its states up to 399: both survivors drop it from 401, the first update needing its state 400
    assert s["leaves"] == [{"peer": 2, "from_step": 401, "from_step_by_survivor": {"0": 401, "1": 401}}]
    from haptic_coop.orchestrator.analysis.reference import simulate

    ref = simulate(cfg, drops={(0, 2): 401, (1, 2): 401})
    assert np.array_equal(res.trace.x_copy[:400, 2], ref.x_copy[:400, 2])
    assert np.array_equal(res.trace.x_copy[:, :2], ref.x_copy[:, :2])
    assert_no_peer_left(s)


def _held_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


@pytest.mark.parametrize(
    "fault,expect",
    [
        (["--no-such-option"], "peer 1 did not start: exited with status 2"),
        ("port", "is the port taken"),
        # (its own connect timeout cut to 1.5 s: the last --connect-timeout is the one taken)
        (["--fault", "unreachable", "--connect-timeout", "1.5"], "cannot reach the orchestrator"),
    ],
)
def test_peer_never_starts(tmp_path, fault, expect):
    held = _held_port() if fault == "port" else None
    try:
        args = ["--listen", f"tcp/127.0.0.1:{held.getsockname()[1]}"] if held else fault
        cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=0.5")
        t = time.monotonic()
        res = execute(cfg, log_dir=tmp_path / "logs", peer_args={1: args})
        took = time.monotonic() - t
    finally:
        if held:
            held.close()
    s = res.summary
    assert s["error"] and "peer 1" in s["error"] and expect in s["error"], s["error"]
    assert took < 10.0, took
    assert s["exit_status"] == 1
    assert _gone([p["pid"] for p in s["peers"] if p["pid"]]) == []


def test_orchestrator_port_taken_is_one_clear_line(tmp_path):
    held = _held_port()
    try:
        port = held.getsockname()[1]
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "orchestrator",
                "run",
                f"{CONFIGS}/three_users_avg.yaml",
                "--out",
                str(tmp_path),
                "--no-plots",
                "--set",
                f'zenoh.listen=["tcp/127.0.0.1:{port}"]',
            ],
            capture_output=True,
            timeout=60,
            cwd=ROOT,
        )
    finally:
        held.close()
    assert p.returncode == 1
    assert b"Traceback" not in p.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert "cannot open its Zenoh session" in s["error"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_to_orchestrator_stops_every_peer_within_2s(tmp_path, sig):
    out = tmp_path / "run"
    orch = _orchestrator(out, "--set", "duration_s=30")
    procs = _wait_running(orch, out)
    time.sleep(2.0)
    pids = [p.pid for p in procs.values()]
    orch.send_signal(sig)
    t = time.monotonic()
    left = _gone(pids, timeout=2.0)
    took = time.monotonic() - t
    assert left == [], f"peers {left} still running {took:.2f} s after the signal"
    _, err = orch.communicate(timeout=30)
    assert orch.returncode == ExitStatus.INTERRUPTED, err.decode()[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["exit_status"] == 130
    assert 0 < s["steps"] < 30000
    assert (out / "trace.npz").exists()
    assert_no_peer_left(s)


@pytest.mark.parametrize(
    "override",
    [
        "duration_s=-1",
        "users=[]",
        "svo.mass_kg=abc",
        "network.loss=150",
        "no_such_key=1",
        "clock=sometimes",
        "network.delay_ms=[1,2",
    ],
)
def test_run_bad_input_exits_2_one_line_nothing_started(tmp_path, override):
    out = tmp_path / "run"
    t = time.monotonic()
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator",
            "run",
            f"{CONFIGS}/three_users_avg.yaml",
            "--out",
            str(out),
            "--set",
            override,
        ],
        capture_output=True,
        timeout=60,
        cwd=ROOT,
    )
    err = p.stderr.decode()
    assert p.returncode == 2, (override, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("orchestrator run: error:"), err
    assert not (out / "logs").exists()  # no peer was launched
    assert time.monotonic() - t < 30


def test_run_bad_config_file_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("users: [1, 2\n  svo: {")
    p = subprocess.run(
        [sys.executable, "-m", "haptic_coop.orchestrator", "run", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        timeout=60,
        cwd=ROOT,
    )
    assert p.returncode == 2 and len(p.stderr.decode().strip().splitlines()) == 1, p.stderr.decode()
    assert not (tmp_path / "o" / "logs").exists()


def test_an_orchestrator_killed_leaves_no_secret_and_no_spool(tmp_path):
    """Issue 24's campaign: after a SIGKILL of the orchestrator (no clean-up of its own) the run's
    credentials file and its rows spool stayed in --out (5 of 6 kills). Its janitor removes them."""
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "haptic_coop.orchestrator", "run", f"{CONFIGS}/three_users_avg.yaml"]
    argv += ["--clock", "lockstep", "--set", "duration_s=600", "--out", str(out), "--no-plots"]
    orch = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    try:
        wait_running(orch, out, 3)
        assert (out / "credentials").exists() and list(out.glob("rows-*"))  # there while it runs
        peers = [p for p in psutil.Process(orch.pid).children(recursive=True)]
        orch.kill()
        orch.wait(10)
    finally:
        if orch.poll() is None:
            orch.kill()
            orch.wait(10)
    deadline = time.monotonic() + 10
    while ((out / "credentials").exists() or list(out.glob("rows-*"))) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not (out / "credentials").exists() and not list(out.glob("rows-*")), sorted(p.name for p in out.iterdir())
    gone, alive = psutil.wait_procs(peers, timeout=10)  # the peers (PR_SET_PDEATHSIG) and the janitor
    assert not alive, [p.cmdline() for p in alive]
