"""Shared helpers of the process tests (real peer processes over Zenoh on 127.0.0.1)."""

from __future__ import annotations

import os
import threading
import time
from typing import Callable

import psutil

from haptic_coop.orchestrator.config import load, resolved

CONFIGS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")


def config(name: str, *overrides: str) -> dict:
    return resolved(load(os.path.join(CONFIGS, name), list(overrides)))


def assert_no_peer_left(summary: dict) -> None:
    for p in summary["peers"]:
        pid = p.get("pid")
        if pid and psutil.pid_exists(pid):
            try:
                proc = psutil.Process(pid)
                alive = proc.status() != psutil.STATUS_ZOMBIE
            except psutil.NoSuchProcess:
                alive = False
            assert not alive, f"peer {p['index']} (pid {pid}) outlived the run"


def when_step(plane, index: int, step: int, action: Callable[[], object], timeout_s: float = 60.0) -> threading.Thread:
    """Run ``action()`` once peer ``index`` reports ``step`` (on a thread: the run goes on). A fault
    placed by step, not by time, lands inside the run however fast the peers step."""

    def wait() -> None:
        deadline = time.monotonic() + timeout_s
        while (plane.statuses().get(index, {}).get("step") or 0) < step and time.monotonic() < deadline:
            time.sleep(0.005)
        action()

    t = threading.Thread(target=wait, daemon=True)
    t.start()
    return t


def wait_running(orch, out, n: int, timeout_s: float = 60.0) -> None:
    """Until every one of the ``n`` peers of the CLI run ``orch`` (a Popen writing into ``out``) says in
    its log that it runs; fails if the command ends first or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    logs = [out / "logs" / f"peer-{i}.log" for i in range(n)]
    while not all(log.exists() and b": running" in log.read_bytes() for log in logs):
        alive = orch.poll() is None
        assert alive and time.monotonic() < deadline, "the run did not start" + (
            f": {orch.stderr.read().decode()[-2000:]}" if not alive and orch.stderr else ""
        )
        time.sleep(0.05)
