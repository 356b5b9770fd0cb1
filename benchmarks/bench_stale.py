"""Realtime drift with stale neighbour states held (the paper) or dead-reckoned (network.stale).

    python benchmarks/bench_stale.py [--pairs 3] [--duration 3] [--delay-ms 5] [--pause-ms 0] [--json FILE]

A realtime run of configs/three_users_avg.yaml, at a delay of ``--delay-ms`` and twice
the exact minimum mass of the slower policy (both stable), with ``network.stale: hold``
(A) and ``extrapolate`` (B), alternated A B A B. Per run: the drift from the model,
``reference_max_error_m`` (messages that missed their step make a realtime run depart
from the seeded reference; the replay of what was used stays exact), the messages that
were late and the deadline misses, with the host's CPU steal. Both policies see the same
machine in the same minutes; what differs is how a late state is used. ``--pause-ms P``
makes the host busy on purpose, the same for both: one peer at a time, in turn, is stopped
(SIGSTOP) for P ms every 250 ms, so its states come late to the others.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import threading
import time
from pathlib import Path

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between
from haptic_coop.orchestrator.engine.run import execute

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "three_users_avg.yaml"
POLICIES = ("hold", "extrapolate")


def configs(duration_s: float, delay_ms: float) -> dict[str, dict]:
    base = resolved(load(CONFIG, ["clock=realtime", f"duration_s={duration_s}", f"network.delay_ms={delay_ms}"]))
    mass = 2.0 * max(
        stability.boundary(variant(base, {"network.stale": p}), "svo.mass_kg").value or 0.0 for p in POLICIES
    )
    return {p: variant(base, {"network.stale": p, "svo.mass_kg": mass}) for p in POLICIES}


def pauser(pause_ms: float, duration_s: float, every_s: float = 0.25):
    """An ``on_started`` hook stopping one peer at a time, in turn, for ``pause_ms`` every ``every_s``
    during the run's ``duration_s``."""

    def on_started(group, plane) -> None:
        def run() -> None:
            k, end = 0, time.monotonic() + duration_s
            while time.monotonic() < end:
                time.sleep(every_s)
                pid = group.peers[k % len(group.peers)].pid
                k += 1
                try:
                    os.kill(pid, signal.SIGSTOP)
                    time.sleep(pause_ms / 1e3)
                    os.kill(pid, signal.SIGCONT)
                except ProcessLookupError:
                    return

        threading.Thread(target=run, daemon=True).start()

    return on_started


def one(cfg: dict, pause_ms: float = 0.0) -> dict:
    t0 = cpu_ticks()
    hook = pauser(pause_ms, float(cfg["duration_s"])) if pause_ms > 0 else None
    s = execute(cfg, join_timeout_s=60.0, on_started=hook).summary
    late = sum(int(link.get("late_by_transport") or 0) for link in s.get("links") or [])
    return {
        "stale": cfg["network"]["stale"],
        "mass_kg": cfg["svo"]["mass_kg"],
        "exit_status": s["exit_status"],
        "reference_max_error_m": s.get("reference_max_error_m"),
        "replay_max_error_m": s.get("replay_max_error_m"),
        "late_messages": late,
        "deadline_miss_rate": s.get("deadline_miss_rate"),
        "steal": steal_between(t0, cpu_ticks()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=int, default=3, help="A B pairs (≥ 3 for a median)")
    ap.add_argument("--duration", type=float, default=3.0, help="seconds per run")
    ap.add_argument("--delay-ms", type=float, default=5.0, help="one-way delay [ms]")
    ap.add_argument("--pause-ms", type=float, default=0.0, help="stop one peer at a time this long every 250 ms")
    ap.add_argument("--json", help="write every run to this file")
    a = ap.parse_args()
    cfgs = configs(a.duration, a.delay_ms)
    runs = []
    for k in range(a.pairs):
        for p in POLICIES:
            r = one(cfgs[p], a.pause_ms)
            runs.append(r)
            print(
                f"pair {k + 1} {p:11s}: drift {r['reference_max_error_m']:.3g} m, "
                f"replay {r['replay_max_error_m']:.3g} m, "
                f"{r['late_messages']} late messages, misses {100 * (r['deadline_miss_rate'] or 0):.2f} %, "
                f"steal {100 * (r['steal'] or 0):.1f} %",
                flush=True,
            )
    for p in POLICIES:
        drift = [r["reference_max_error_m"] for r in runs if r["stale"] == p]
        print(f"{p}: drift median {statistics.median(drift):.3g} m (range {min(drift):.3g}-{max(drift):.3g})")
    if a.json:
        Path(a.json).write_text(json.dumps(runs, indent=2) + "\n")
    return 0 if all(r["exit_status"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
