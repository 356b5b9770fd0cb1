"""Does a run's length cost anything before it runs? Lateness at step 1 and peer RSS against duration_s.

    python benchmarks/bench_duration.py [--durations 10,600,3600] [--after 3] [--rounds 3] [--json FILE]

For each duration, a realtime run of configs/three_users_avg.yaml (3 peers) is started and,
``--after`` seconds into the loop, every peer's resident memory is read (psutil) and the
run is stopped; the lateness of update 1 comes from the peers' recorded rows. Durations
alternate round by round (10, 600, 3600, 10, 600, …) so drift on a shared host hits all
alike; the host's CPU steal over each run is reported beside it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import threading
import time
from pathlib import Path

import psutil

from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between
from haptic_coop.orchestrator.engine.run import execute

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "three_users_avg.yaml"


def one(duration_s: float, after_s: float) -> dict:
    cfg = resolved(load(CONFIG, ["clock=realtime", f"duration_s={duration_s}"]))
    rss: list[float] = []

    def on_started(group, plane) -> None:
        def sample() -> None:
            time.sleep(after_s)
            for p in group.peers:
                try:
                    rss.append(psutil.Process(p.pid).memory_info().rss / 2**20)
                except psutil.Error:
                    pass
            plane.stop()

        threading.Thread(target=sample, daemon=True).start()

    t0 = cpu_ticks()
    res = execute(cfg, join_timeout_s=120, on_started=on_started)
    t1 = cpu_ticks()
    first = [
        int(r.arrays["lateness_ns"][1]) / 1e3 for r in res.results if r is not None and len(r.arrays["x_copy"]) > 1
    ]
    return {
        "duration_s": duration_s,
        "rss_mib": rss,
        "lateness_step1_us": first,
        "steal": steal_between(t0, t1) or 0.0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--durations", default="10,600,3600")
    ap.add_argument("--after", type=float, default=3.0, help="seconds into the loop when RSS is read")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", help="write every measurement to this file")
    a = ap.parse_args()
    durations = [float(x) for x in a.durations.split(",")]
    rows = [one(d, a.after) for _ in range(a.rounds) for d in durations]
    for d in durations:
        mine = [r for r in rows if r["duration_s"] == d]
        rss = [x for r in mine for x in r["rss_mib"]]
        late = [x for r in mine for x in r["lateness_step1_us"]]
        print(
            f"duration {d:>6g} s: peer RSS median {statistics.median(rss):.1f} MiB "
            f"(range {min(rss):.1f}-{max(rss):.1f}), "
            f"lateness at step 1 median {statistics.median(late):.0f} µs (max {max(late):.0f}), "
            f"steal {min(r['steal'] for r in mine):.1%}-{max(r['steal'] for r in mine):.1%}"
        )
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
