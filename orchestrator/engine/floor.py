"""The floor of a realtime measurement: N bare loops on this machine, no network, no model.

Each is a process running the peer's own clock alone (``python -m haptic_coop.peer.process.floor``:
the same scheduling policy, timer slack and sleep-then-spin), ticking absolute deadlines
for ``duration_s`` and doing nothing else. Their deadline-miss rate is what this machine
gives any N processes at that rate right now; a realtime run's miss rate is judged against
it (orchestrator.engine.scale: capacity as a ratio to the floor), measured in the same minutes.
"""

from __future__ import annotations

import json
import subprocess
import sys

from haptic_coop.network.wire.timebase import now_ns

FLOOR_MODULE = "haptic_coop.peer.process.floor"  # a bare loop with the peer's clock
START_LEAD_S = 1.0  # the common first deadline, after every interpreter is up (+ 0.1 s per loop)
GRACE_S = 30.0  # beyond the run: a loop not back by then is killed

__all__ = ["floor_miss_rate"]


def floor_miss_rate(*, n: int, duration_s: float, rate_hz: float, warmup_s: float = 0.0) -> float | None:
    """The deadline-miss rate (lateness > one period) of ``n`` bare loops at ``rate_hz`` [Hz] for
    ``duration_s`` [s], over every loop's ticks after its first ``warmup_s`` [s]; None if a loop
    failed or did not come back in time. No loop outlives the call."""
    lead_s = START_LEAD_S + 0.1 * n
    args = [
        sys.executable,
        "-m",
        FLOOR_MODULE,
        f"--start-ns={now_ns() + int(lead_s * 1e9)}",
        f"--period-ns={round(1e9 / rate_hz)}",
        f"--ticks={int(duration_s * rate_hz)}",
        f"--warm={int(warmup_s * rate_hz)}",
    ]
    procs = [subprocess.Popen(args, stdout=subprocess.PIPE, text=True) for _ in range(n)]
    try:
        outs = [p.communicate(timeout=lead_s + duration_s + GRACE_S)[0] for p in procs]
        counts = [json.loads(o) for o in outs]
    except (subprocess.TimeoutExpired, ValueError):
        return None
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    ticks = sum(c["ticks"] for c in counts)
    return sum(c["misses"] for c in counts) / ticks if ticks else 0.0
