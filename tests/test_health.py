"""A run's health: ok, or degraded with the measured reasons, and exit 4 with --strict."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from orchestrator.report.health import health

HOG = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    pass\n"


def _summary(clock="realtime", misses=0.0, late=0, delivered=1000):
    return {
        "clock": clock,
        "deadline_miss_rate": misses,
        "peers": [{"lateness_us_max": 1500.0, "cpu_us_per_step": 90.0}],
        "links": [{"late_by_transport": late, "delivered": delivered}],
    }


def test_the_thresholds():
    assert health(_summary(misses=0.005), 0.0)["verdict"] == "ok"
    h = health(_summary(misses=0.02), 0.3, load=(5.0, 2))
    assert h["verdict"] == "degraded" and h["deadline_miss_rate"] == 0.02
    assert [r.split()[0] for r in h["reasons"]] == ["2.0%", "the", "the"]  # misses, then steal, then load
    h = health(_summary(late=50), 0.0)
    assert h["verdict"] == "degraded" and h["late_message_rate"] == 0.05 and "older neighbour states" in h["reasons"][0]
    assert health(_summary(misses=0.02), 0.0, max_miss_rate=0.05)["verdict"] == "ok"
    lockstep = health(_summary("lockstep", misses=0.5), None)
    assert (
        lockstep["verdict"] == "ok" and lockstep["deadline_miss_rate"] is None and lockstep["max_lateness_us"] is None
    )


@pytest.mark.processes
def test_a_quiet_lockstep_run_is_ok(cli, tmp_path):
    proc = cli(
        "run",
        "configs/three_users_avg.yaml",
        "--clock",
        "lockstep",
        "--out",
        tmp_path,
        "--json",
        "--no-plots",
        "--strict",
        "--set",
        "duration_s=0.5",
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["health"]["verdict"] == "ok"
    assert "warning" not in proc.stderr


@pytest.mark.processes
def test_a_busy_machine_makes_a_degraded_run(cli, tmp_path):
    """CPU-bound processes, favoured by the scheduler, beside a realtime run whose peers run with
    the normal scheduler: they miss deadlines, the run says so, exits 0, and 4 with --strict."""
    env = {**os.environ, "HAPTIC_RT_PRIORITY": "0"}
    for strict, expected in ((False, 0), (True, 4)):
        hogs = [
            subprocess.Popen(
                ["nice", "-n", "-15" if os.geteuid() == 0 else "0", sys.executable, "-c", HOG.format(s=12)]
            )
            for _ in range(6)
        ]
        try:
            time.sleep(0.5)
            proc = cli(
                "run",
                "configs/three_users_avg.yaml",
                "--out",
                tmp_path / str(strict),
                "--json",
                "--no-plots",
                *(["--strict"] if strict else []),
                "--set",
                "duration_s=2",
                env=env,
            )
        finally:
            for h in hogs:
                h.kill()
                h.wait()
        s = json.loads(proc.stdout)
        assert proc.returncode == expected, (proc.stderr, s["health"])
        assert s["health"]["verdict"] == "degraded" and s["health"]["reasons"], s["health"]
        assert "warning: degraded run" in proc.stderr and proc.stderr.count("warning") == 1
