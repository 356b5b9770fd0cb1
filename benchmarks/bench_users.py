"""Many users in lockstep: do N real peer processes complete, equal to the reference, every time?

    python benchmarks/bench_users.py [--n 32,64] [--tries 5] [--duration 1] [--json FILE]

Each try is one ``orchestrator.engine.run.execute`` of configs/scaling.yaml with
``users.count = N``, lockstep, ``duration_s`` seconds of model time (1 kHz). A try
*completes* when its exit status is 0: every peer ran every planned step and the result is
the reference's bit for bit (``reference_max_error_m`` 0.0; the verdict is the run's own).
Per try: the wall time of the whole run (launch, join, steps, collection) and of the
stepping alone, the peak resident memory of every peer (``peak_rss_kb`` from its trace:
median and max over the N peers), the orchestrator's own peak (this process), the load
average and the CPU steal during the try. Not in CI: 64 peers on 2 cores take minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between
from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.orchestrator.engine.scale import SAFE_MASS_FACTOR
from haptic_coop.peer.process.main import peak_rss_kb

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "scaling.yaml"


def one(n: int, duration_s: float) -> dict:
    cfg = resolved(load(str(CONFIG), [f"users.count={n}", "clock=lockstep", f"duration_s={duration_s}"]))
    # The config's 0.15 kg is unstable from N = 5 on: the run would only compare infinities.
    # 1.5 × the exact minimum mass, as the capacity runs of `orchestrator scale` do.
    if not stability.is_stable(cfg):
        cfg = variant(cfg, {"svo.mass_kg": SAFE_MASS_FACTOR * stability.boundary(cfg, "svo.mass_kg").value})
    load_before = os.getloadavg()[0]
    ticks0 = cpu_ticks()
    t = time.monotonic()
    res = execute(cfg, join_timeout_s=60.0)
    wall = time.monotonic() - t
    ticks1 = cpu_ticks()
    s = res.summary
    rss = [p["peak_rss_kb"] / 1024 for p in s["peers"] if p.get("peak_rss_kb")]
    return {
        "n": n,
        "exit_status": s["exit_status"],
        "error": s["error"],
        "completed": s["exit_status"] == 0,
        "mass_kg": float(cfg["svo"]["mass_kg"]),
        "stable": s["stable"],
        "steps": s["steps"],
        "reference_max_error_m": s["reference_max_error_m"],
        "wall_s_total": wall,  # launch to the last peer reaped
        "wall_s_stepping": s["wall_s"],  # the start to the last peer done
        "peer_peak_rss_mb_median": statistics.median(rss) if rss else None,
        "peer_peak_rss_mb_max": max(rss) if rss else None,
        "orchestrator_peak_rss_mb": peak_rss_kb() / 1024,  # this process, over every try so far
        "load_avg_1min_before": load_before,
        "cpu_steal_fraction": steal_between(ticks0, ticks1),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", default="32,64", help="comma-separated numbers of users")
    ap.add_argument("--tries", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1.0, help="model time per run [s]")
    ap.add_argument("--json", help="write every try to this file")
    args = ap.parse_args()
    tries = []
    for n in (int(x) for x in args.n.split(",")):
        for k in range(args.tries):
            r = one(n, args.duration)
            tries.append(r)
            print(
                f"N={n} try {k + 1}: exit {r['exit_status']}, m_O {r['mass_kg']:.3f} kg, stable {r['stable']}, "
                f"{r['steps']} steps, error vs reference "
                f"{r['reference_max_error_m']}, {r['wall_s_total']:.1f} s ({r['wall_s_stepping']:.1f} s stepping), "
                f"peer peak RSS median {r['peer_peak_rss_mb_median']:.0f} MB max {r['peer_peak_rss_mb_max']:.0f} MB, "
                f"load {r['load_avg_1min_before']:.1f}, steal {r['cpu_steal_fraction'] or 0:.1%}"
                + (f" — {r['error']}" if r["error"] else ""),
                flush=True,
            )
    for n in sorted({t["n"] for t in tries}):
        mine = [t for t in tries if t["n"] == n]
        done = sum(t["completed"] for t in mine)
        walls = [t["wall_s_total"] for t in mine]
        print(
            f"N={n}: {done} of {len(mine)} completed, equal to the reference; wall {min(walls):.0f}-{max(walls):.0f} s"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(tries, indent=2) + "\n")
    return 0 if all(t["completed"] for t in tries) else 1


if __name__ == "__main__":
    sys.exit(main())
