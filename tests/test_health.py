"""A run's health: ok, or degraded with the measured reasons, and exit 4 with --strict."""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import subprocess
import sys
import time

import pytest

from haptic_coop.orchestrator.report.health import health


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


def _pause_peers_while(proc: subprocess.Popen, every_s: float = 0.25, pause_s: float = 0.04) -> int:
    """Until ``proc`` exits, stop every peer process under it for ``pause_s`` every ``every_s``:
    what a host that takes the CPU away does to a 1 kHz loop, on demand. Returns the pauses made."""
    import psutil

    pauses = 0
    while proc.poll() is None:
        time.sleep(every_s)
        try:
            peers = [c for c in psutil.Process(proc.pid).children(recursive=True) if "peer" in " ".join(c.cmdline())]
        except psutil.Error:
            continue
        for c in peers:
            with contextlib.suppress(psutil.Error):
                c.suspend()
        time.sleep(pause_s)
        for c in peers:
            with contextlib.suppress(psutil.Error):
                c.resume()
        pauses += bool(peers)
    return pauses


@pytest.mark.processes
def test_a_busy_machine_makes_a_degraded_run(tmp_path):
    """A realtime run whose peers lose the CPU for 40 ms every 250 ms (as on a host that steals
    it) misses well over 1 % of its deadlines: the run says so, exits 0, and 4 with --strict."""
    from conftest import ROOT

    for strict, expected in ((False, 0), (True, 4)):
        args = ["run", "configs/three_users_avg.yaml", "--out", tmp_path / str(strict), "--json", "--no-plots"]
        args += ["--strict"] * strict + ["--set", "duration_s=2"]
        cmd = [sys.executable, "-m", "haptic_coop.orchestrator", *map(str, args)]
        with subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
            with concurrent.futures.ThreadPoolExecutor(1) as pool:
                pauses = pool.submit(_pause_peers_while, proc)
                stdout, stderr = proc.communicate(timeout=120)
                assert pauses.result() >= 4
        s = json.loads(stdout)
        assert proc.returncode == expected, (stderr, s["health"])
        assert s["health"]["verdict"] == "degraded" and s["health"]["deadline_miss_rate"] > 0.01, s["health"]
        assert s["health"]["reasons"][0].startswith(f"{s['health']['deadline_miss_rate']:.1%}"), s["health"]
        assert "warning: degraded run" in stderr and stderr.count("warning") == 1
