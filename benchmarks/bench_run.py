"""Benchmark of `orchestrator run` (not a timed test): real peer processes over Zenoh on 127.0.0.1.

    python benchmarks/bench_run.py [--repeats 3] [--duration 5] [--json]
    sudo .venv/bin/python benchmarks/bench_run.py --hosts [--repeats 3] [--duration 5] [--json]

realtime, 3 peers, Td = 1 ms: deadline-miss rate, lateness p50/p99/max (all peers' ticks
pooled), messages late by transport, replay/reference errors.
lockstep, 3 peers: simulated steps per wall second (wall time from the start message to
the last peer done), against real time (rate_hz steps per second).
``--hosts`` (root): every repeat runs both clocks three ways, alternated: every peer local on
127.0.0.1 (the baseline), one peer per network namespace in the peer topology, and in the
client topology (through the orchestrator's router); lockstep speed is also given as a ratio
to the same repeat's baseline (median over the repeats), with the CPU steal of the run.
Figures measured while other jobs share the machine are pessimistic.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between
from haptic_coop.orchestrator.engine.run import execute

CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs", "three_users_avg.yaml")


TESTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests")  # tests/_netlab.py


def realtime(duration: float, extra: tuple[str, ...] = ()) -> dict:
    cfg = resolved(load(CONFIG, ["clock=realtime", f"duration_s={duration}", *extra]))
    res = execute(cfg)
    s = res.summary
    late = np.concatenate([r.arrays["lateness_ns"][1:] for r in res.results if r is not None]) / 1000.0
    ticks = late.size
    return {
        "clock": "realtime",
        "peers": 3,
        "steps": s["steps"],
        "ticks": ticks,
        "miss_rate": float(np.mean(late > 1000.0)) if ticks else None,
        "lateness_us_p50": float(np.percentile(late, 50)),
        "lateness_us_p99": float(np.percentile(late, 99)),
        "lateness_us_max": float(late.max()),
        "late_messages": int(sum(link["late_by_transport"] for link in s["links"])),
        "messages": int(sum(link["sent"] for link in s["links"])),
        "replay_max_error_m": s["replay_max_error_m"],
        "reference_max_error_m": s["reference_max_error_m"],
        "sched": sorted({r.stats.get("sched") for r in res.results if r is not None}),
        "error": s["error"],
    }


def lockstep(duration: float, extra: tuple[str, ...] = ()) -> dict:
    cfg = resolved(load(CONFIG, ["clock=lockstep", f"duration_s={duration}", *extra]))
    res = execute(cfg)
    s = res.summary
    peer_wall = max(r.stats["wall_s"] for r in res.results if r is not None)
    rate = s["steps"] / peer_wall
    return {
        "clock": "lockstep",
        "peers": 3,
        "steps": s["steps"],
        "wall_s": peer_wall,
        "steps_per_s": rate,
        "x_real_time": rate / float(cfg["rate_hz"]),
        "reference_max_error_m": s["reference_max_error_m"],
        "error": s["error"],
    }


def hosts(repeats: int, duration: float) -> list[dict]:
    """--hosts: loopback / netns-peer / netns-client, both clocks, alternated within every repeat."""
    sys.path.insert(0, TESTS)
    import _netlab

    reason = _netlab.unavailable()
    if reason:
        raise SystemExit(f"--hosts: {reason}")
    _netlab.remove_stale()
    rows = []
    with _netlab.Lab(3) as lab:
        arms = {
            "loopback": (),
            "netns-peer": ("hosts=" + json.dumps(lab.hosts()), "zenoh.mode=peer"),
            "netns-client": ("hosts=" + json.dumps(lab.hosts()), "zenoh.mode=client"),
        }
        for k in range(repeats):
            t0 = cpu_ticks()
            for arm, extra in arms.items():
                for run in (realtime, lockstep):
                    rows.append({"arm": arm, "repeat": k, **run(duration, extra)})
            rows.append({"clock": "steal", "repeat": k, "cpu_steal_fraction": steal_between(t0, cpu_ticks()) or 0.0})
    speed = {(r["arm"], r["repeat"]): r["steps_per_s"] for r in rows if r["clock"] == "lockstep" and not r["error"]}
    for arm in ("netns-peer", "netns-client"):
        ratios = [
            speed[arm, k] / speed["loopback", k]
            for k in range(repeats)
            if (arm, k) in speed and ("loopback", k) in speed
        ]
        median = float(np.median(ratios)) if ratios else None
        rows.append({"clock": "ratio", "arm": arm, "lockstep_speed_to_loopback": ratios, "median": median})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--hosts", action="store_true", help="also one peer per network namespace, both topologies (root)")
    a = ap.parse_args()
    rows = []
    if a.hosts:
        rows = hosts(a.repeats, a.duration)
    else:
        for _ in range(a.repeats):
            rows.append(realtime(a.duration))
            rows.append(lockstep(a.duration))
    if a.json:
        json.dump(rows, sys.stdout, indent=2)
        print()
        return 0
    print(f"load average: {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} cores")
    for r in rows:
        where = f"{r['arm']:<13}" if "arm" in r else ""
        if r["clock"] == "steal":
            print(f"repeat {r['repeat']}: CPU steal {100 * r['cpu_steal_fraction']:.2f} %")
        elif r["clock"] == "ratio":
            each = ", ".join(f"{x:.2f}" for x in r["lockstep_speed_to_loopback"])
            print(f"{r['arm']} lockstep speed / loopback: median ×{r['median']:.2f} ({each})")
        elif r["error"]:
            print(f"{where}{r['clock']}: error: {r['error']}")
        elif r["clock"] == "realtime":
            print(
                f"{where}realtime 3 peers {r['steps']} steps: misses {r['miss_rate']:.3%}  "
                f"lateness p50 {r['lateness_us_p50']:.0f} µs"
                f"  p99 {r['lateness_us_p99']:.0f} µs  max {r['lateness_us_max']:.0f} µs  late msgs "
                f"{r['late_messages']}/{r['messages']}  replay err {r['replay_max_error_m']}  sched {r['sched']}"
            )
        else:
            print(
                f"{where}lockstep 3 peers {r['steps']} steps: {r['steps_per_s']:.0f} steps/s = "
                f"{r['x_real_time']:.2f}× real time"
                f"  reference err {r['reference_max_error_m']}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
