"""Fault-injection benchmark: runs of 3 real peer processes, each killing a random peer
(SIGKILL) at a random step; reports how many runs completed as documented, whether the survivors
finished every step and stayed stable, and how many processes were left behind (must be 0).

    python benchmarks/bench_faults.py [--runs 20] [--duration 2] [--clock mixed|lockstep|realtime] [--json]
    sudo .venv/bin/python benchmarks/bench_faults.py --cut [--lease-ms 1000] [--runs 6] [--duration 4]

A run "completed" when the orchestrator returned exit status 3 (peer failed) with that peer
marked failed, its last step and exit recorded, and every survivor at n_steps. Processes left:
the run's peer pids still alive, plus any process whose command line names the run id.

``--cut`` (root): one peer per network namespace (tests/_netlab.py); instead of a SIGKILL the
victim's namespace is cut off (its veth taken down) at the random step, so it is noticed
only through Zenoh (the liveliness lease) and the survivors' links to it must time out.
Reported besides: the run's wall time and the survivors' loop wall time (what the cut cost
them), and processes left in any namespace. ``--lease-ms L``: every session with
``transport.link.tx.lease`` L ms (Zenoh's default 10 000) and ``block.wait_before_close`` L ms
(default 5 000).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sys
import threading
import time

import psutil

from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.peer.model.params import n_steps as config_steps

CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "three_users_avg.yaml")
TESTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests")  # tests/_netlab.py


def fast_failure(lease_ms: int) -> dict:
    """Zenoh options: a vanished host noticed after ``lease_ms``; a blocked put gives up as soon."""
    return {
        "transport.link.tx.lease": lease_ms,  # ms
        "transport.link.tx.queue.congestion_control.block.wait_before_close": lease_ms * 1000,  # µs
    }


def _left(pids: list[int], run_id: str) -> list[int]:
    time.sleep(0.2)
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    for p in psutil.process_iter(["pid", "cmdline"]):
        try:
            if run_id in " ".join(p.info["cmdline"] or ()) and p.pid not in out:
                out.append(p.pid)
        except psutil.Error:
            pass
    return out


def one(k: int, clock: str, duration: float, rnd: random.Random) -> dict:
    cfg = resolved(load(CONFIG, [f"clock={clock}", f"duration_s={duration}"]))
    n_steps = config_steps(cfg)
    victim, at_step = rnd.randrange(3), rnd.randrange(1, int(n_steps * 0.9))
    killed = {}

    def killer(group, link):
        def run():
            while True:
                st = link.status.get(victim, {})
                if int(st.get("step", 0) or 0) >= at_step or st.get("phase") in ("done", "stopped"):
                    break
                time.sleep(0.002)
            killed["step_seen"] = int(link.status.get(victim, {}).get("step", 0) or 0)
            killed["t_ns"] = time.time_ns()
            os.kill(group.peers[victim].pid, signal.SIGKILL)

        threading.Thread(target=run, daemon=True).start()

    t = time.monotonic()
    res = execute(cfg, on_started=killer)
    wall = time.monotonic() - t
    s = res.summary
    pids = [p["pid"] for p in s.get("peers", []) if p.get("pid")]
    left = _left(pids, s["run_id"])
    dead = s["peers"][victim] if s.get("peers") else {}
    survivors = [p for p in s.get("peers", []) if p["index"] != victim]
    completed = (
        s.get("exit_status") == ExitStatus.PEER_FAILED
        and s.get("failed_peers") == [victim]
        and dead.get("exit") == -signal.SIGKILL
        and dead.get("last_step") is not None
        and all(p.get("steps") == n_steps for p in survivors)
    )
    detect_ms = (dead.get("detected_at_ns", 0) - killed.get("t_ns", 0)) / 1e6 if "t_ns" in killed else None
    return {
        "run": k,
        "clock": clock,
        "victim": victim,
        "kill_at_step": at_step,
        "last_step": dead.get("last_step"),
        "steps_collected": dead.get("steps_collected"),
        "exit_status": s.get("exit_status"),
        "completed": bool(completed),
        "survivors_stable": bool(s.get("stable")),
        "detect_ms": detect_ms,
        "replay_max_error_m": s.get("replay_max_error_m"),
        "reference_max_error_m": s.get("reference_max_error_m"),
        "leaves": s.get("leaves"),
        "processes_left": len(left),
        "wall_s": wall,
        "error": s.get("error"),
    }


def one_cut(k: int, clock: str, duration: float, rnd: random.Random, lab, lease_ms: int | None) -> dict:
    """One run with the victim's namespace cut off at a random step (see the module docstring)."""
    extra = ["hosts=" + json.dumps(lab.hosts())]
    if lease_ms:
        extra.append("zenoh.options=" + json.dumps(fast_failure(lease_ms)))
    cfg = resolved(load(CONFIG, [f"clock={clock}", f"duration_s={duration}", *extra]))
    n_steps = config_steps(cfg)
    victim, at_step = rnd.randrange(3), rnd.randrange(100, int(n_steps * 0.5))
    cut: dict = {}

    def cutter(group, plane):
        def run():
            while int(plane.statuses().get(victim, {}).get("step", 0) or 0) < at_step:
                time.sleep(0.002)
            cut["t_ns"] = time.time_ns()
            lab.link_down(victim)

        threading.Thread(target=run, daemon=True).start()

    t = time.monotonic()
    res = execute(cfg, on_started=cutter)
    wall = time.monotonic() - t
    s = res.summary
    dead = s["peers"][victim]
    survivors = [p for p in s["peers"] if p["index"] != victim]
    left = lab.pids()
    lab.down()  # a fresh lab for the next run: the cut link stays down
    lab.up()
    return {
        "run": k,
        "clock": clock,
        "victim": victim,
        "cut_at_step": at_step,
        "last_step": dead.get("last_step"),
        "exit_status": s["exit_status"],
        "completed": s["exit_status"] == ExitStatus.PEER_FAILED
        and s["failed_peers"] == [victim]
        and all(p["steps"] == n_steps for p in survivors),
        "survivors_stable": bool(s.get("stable")),
        "detect_ms": (dead.get("detected_at_ns", 0) - cut["t_ns"]) / 1e6 if "t_ns" in cut else None,
        "survivor_loop_wall_s": max(
            r.stats.get("wall_s") or 0.0 for i, r in enumerate(res.results) if r is not None and i != victim
        ),
        "replay_max_error_m": s.get("replay_max_error_m"),
        "processes_left": len(left),
        "wall_s": wall,
        "exit_how": dead.get("exit_how"),
        "error": s.get("error"),
    }


def report(a, rows: list[dict], total: dict) -> int:
    """Every run (--json) or the totals, on stdout; 0 if every run completed as documented and left nothing."""
    if a.json:
        json.dump({"runs": rows, "total": total}, sys.stdout, indent=2)
        print()
    else:
        print(json.dumps(total))
    return 0 if total["processes_left"] == 0 and total["completed"] == total["runs"] else 1


def cut_runs(a, rnd: random.Random) -> int:
    sys.path.insert(0, TESTS)
    import _netlab

    reason = _netlab.unavailable()
    if reason:
        raise SystemExit(f"--cut: {reason}")
    _netlab.remove_stale()
    rows = []
    with _netlab.Lab(3) as lab:
        for k in range(a.runs):
            clock = a.clock if a.clock != "mixed" else ("lockstep", "realtime")[k % 2]
            r = one_cut(k, clock, a.duration, rnd, lab, a.lease_ms)
            rows.append(r)
            if not a.json:
                print(
                    f"run {k:2d} {clock:8s} cut peer {r['victim']} at step {r['cut_at_step']:5d}: exit "
                    f"{r['exit_status']}, detected in {r['detect_ms']:.0f} ms, "
                    f"survivors' loop {r['survivor_loop_wall_s']:.1f} s, "
                    f"run {r['wall_s']:.1f} s, replay err {r['replay_max_error_m']}, left {r['processes_left']} "
                    f"({r['exit_how']}){'' if r['completed'] else ' NOT AS DOCUMENTED: ' + str(r['error'])}",
                    flush=True,
                )
    total = {
        "runs": len(rows),
        "completed": sum(r["completed"] for r in rows),
        "processes_left": sum(r["processes_left"] for r in rows),
        "detect_ms": [round(r["detect_ms"]) for r in rows if r["detect_ms"] is not None],
        "survivor_loop_wall_s": [round(r["survivor_loop_wall_s"], 1) for r in rows],
        "lease_ms": a.lease_ms,
        "collateral": [r["run"] for r in rows if r["exit_status"] == 3 and not r["completed"]],
        "load_avg_1min": os.getloadavg()[0],
    }
    return report(a, rows, total)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--clock", default="mixed", choices=["mixed", "lockstep", "realtime"])
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cut", action="store_true", help="cut a peer's network namespace off instead (root)")
    ap.add_argument("--lease-ms", type=int, help="--cut: Zenoh lease and wait_before_close (default: Zenoh's)")
    a = ap.parse_args()
    rnd = random.Random(a.seed)
    if a.cut:
        return cut_runs(a, rnd)
    rows = []
    for k in range(a.runs):
        clock = a.clock if a.clock != "mixed" else ("lockstep", "realtime")[k % 2]
        r = one(k, clock, a.duration, rnd)
        rows.append(r)
        if not a.json:
            print(
                f"run {k:2d} {clock:8s} kill peer {r['victim']} at step {r['kill_at_step']:5d}: last step "
                f"{r['last_step']}, collected {r['steps_collected']}, exit {r['exit_status']}, detected in "
                f"{r['detect_ms'] if r['detect_ms'] is None else round(r['detect_ms'], 1)} ms, "
                f"stable {r['survivors_stable']}, replay err {r['replay_max_error_m']}, reference err "
                f"{r['reference_max_error_m']}, dropped from {[x['from_step_by_survivor'] for x in r['leaves'] or []]}"
                ", "
                f"left {r['processes_left']}",
                flush=True,
            )
    total = {
        "runs": len(rows),
        "completed": sum(r["completed"] for r in rows),
        "survivors_stable": sum(r["survivors_stable"] for r in rows),
        "processes_left": sum(r["processes_left"] for r in rows),
        "detect_ms_max": max((r["detect_ms"] for r in rows if r["detect_ms"] is not None), default=None),
        "lockstep_replay_exact": sum(r["replay_max_error_m"] == 0.0 for r in rows if r["clock"] == "lockstep"),
        "lockstep_reference_exact": sum(r["reference_max_error_m"] == 0.0 for r in rows if r["clock"] == "lockstep"),
        "realtime_replay_max_error_m": max(
            (r["replay_max_error_m"] or 0.0 for r in rows if r["clock"] == "realtime"), default=None
        ),
        "load_avg_1min": os.getloadavg()[0],
    }
    return report(a, rows, total)


if __name__ == "__main__":
    sys.exit(main())
