"""A bare loop: the peer's clock alone, ticking absolute deadlines and doing nothing else.

    python -m haptic_coop.peer.process.floor --start-ns NS --period-ns NS --ticks K [--warm W]

prints one JSON line, {"misses": …, "ticks": …}: the ticks after the first W that started
more than one period late. The orchestrator runs N of them side by side as the floor of a
realtime measurement (orchestrator.engine.floor): what this machine gives any N processes
at that rate, with the peer's own scheduling, timer slack and sleep-then-spin.
"""

from __future__ import annotations

import argparse
import json

from haptic_coop.peer.process.clock import RealtimeClock, tune_for_realtime


def bare_loop(*, start_ns: int, period_ns: int, ticks: int, warm: int = 0) -> dict[str, int]:
    """Ticks 1 … ``ticks`` at ``start_ns + k·period_ns`` [ns, the peer clock]; misses after the first ``warm``."""
    tune_for_realtime()
    clock = RealtimeClock(start_ns, period_ns)
    misses = 0
    for k in range(1, ticks + 1):
        clock.wait(k)
        misses += k > warm and clock.late_ns > period_ns
    return {"misses": misses, "ticks": max(0, ticks - warm)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m haptic_coop.peer.process.floor", description=__doc__.split("\n")[0])
    ap.add_argument("--start-ns", type=int, required=True, help="the first deadline's base (peer clock) [ns]")
    ap.add_argument("--period-ns", type=int, required=True, help="1/rate_hz [ns]")
    ap.add_argument("--ticks", type=int, required=True, help="ticks to run")
    ap.add_argument("--warm", type=int, default=0, help="first ticks not counted")
    a = ap.parse_args(argv)
    if a.period_ns <= 0 or a.ticks < 0 or a.warm < 0:
        ap.error("--period-ns must be > 0, --ticks and --warm ≥ 0")
    print(json.dumps(bare_loop(start_ns=a.start_ns, period_ns=a.period_ns, ticks=a.ticks, warm=a.warm)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
