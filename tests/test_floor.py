"""The floor of a realtime measurement (N bare loops) and the capacity judged against it."""

from __future__ import annotations

import json
import subprocess
import sys

from haptic_coop.network.wire.timebase import now_ns
from haptic_coop.orchestrator.engine.scale import CAPACITY_FACTOR, capacity, vs_floor
from haptic_coop.peer.process.floor import bare_loop


def test_a_loop_started_in_the_past_misses_every_counted_tick():
    # Deadlines a second ago: every tick starts ~1 s late, far more than one 1 ms period.
    out = bare_loop(start_ns=now_ns() - 1_000_000_000, period_ns=1_000_000, ticks=50, warm=10)
    assert out == {"misses": 40, "ticks": 40}


def test_a_slow_loop_misses_nothing():
    # 50 ms periods: a tick would have to start 50 ms late to count.
    out = bare_loop(start_ns=now_ns() + 20_000_000, period_ns=50_000_000, ticks=4)
    assert out == {"misses": 0, "ticks": 4}


def test_the_process_prints_its_counts_and_rejects_bad_values():
    args = [
        sys.executable,
        "-m",
        "haptic_coop.peer.process.floor",
        f"--start-ns={now_ns() - 10**9}",
        "--period-ns=1000000",
    ]
    done = subprocess.run([*args, "--ticks=5"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and json.loads(done.stdout) == {"misses": 5, "ticks": 5}
    bad = subprocess.run([*args, "--ticks=-1"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--ticks" in bad.stderr and "Traceback" not in bad.stderr


def test_capacity_is_the_largest_n_within_the_factor_of_its_floor():
    ticks = 10_000
    assert vs_floor(0.0, 0.0, ticks) == 1.0  # nothing missed either way
    assert vs_floor(0.01, 0.004, ticks) == (0.01 + 1e-4) / (0.004 + 1e-4)
    assert vs_floor(None, 0.0, ticks) is None and vs_floor(0.01, None, ticks) is None  # a failed floor
    rows = [
        {"n": 2, "miss_rate_vs_floor": 1.0},
        {"n": 4, "miss_rate_vs_floor": CAPACITY_FACTOR},
        {"n": 6, "miss_rate_vs_floor": CAPACITY_FACTOR * 1.01},
        {"n": 8, "miss_rate_vs_floor": None},  # the run failed
    ]
    assert capacity(rows) == 4
    assert capacity(rows[2:]) is None
