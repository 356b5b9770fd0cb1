"""Sweeps on a real Dask cluster on 127.0.0.1 (``dask scheduler`` and two ``dask worker`` processes
started here): the rows of this process, bit for bit and in grid order; a worker that dies costs no
point; a scheduler that does not answer is one line and exit 2; Ctrl-C cancels what is outstanding."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import haptic_coop as hc
from haptic_coop.orchestrator.engine import executors

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.processes

VARY = {"svo.mass_kg": [0.06, 0.08, 0.1, 0.12], "scheme": ["traditional", "averaged"]}


class Cluster:
    """A scheduler and ``workers`` single-threaded workers (each under a nanny, which restarts it)."""

    def __init__(self, folder: Path, workers: int = 2, env: dict[str, str] | None = None):
        self.env = {**os.environ, **(env or {})}
        file = folder / "scheduler.json"
        common = ["--no-dashboard", "--host", "127.0.0.1"]
        self.procs = [self._start(["scheduler", "--port", "0", "--scheduler-file", str(file), *common], folder)]
        deadline = time.monotonic() + 60
        while not file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        self.address = json.loads(file.read_text())["address"]
        for _ in range(workers):
            self.procs.append(self._start(["worker", self.address, "--nthreads", "1", *common], folder))
        self.client = distributed.Client(self.address, timeout="30s", set_as_default=False)
        if workers:
            self.client.wait_for_workers(workers, timeout=60)

    def _start(self, args: list[str], folder: Path) -> subprocess.Popen:
        log = open(folder / f"{args[0]}-{len(getattr(self, 'procs', []))}.log", "w")
        return subprocess.Popen(
            [sys.executable, "-m", "dask", *args], stdout=log, stderr=log, env=self.env, start_new_session=True
        )

    def worker_pids(self) -> list[int]:
        return sorted(self.client.run(os.getpid).values())

    def close(self) -> None:
        self.client.close()
        for p in self.procs:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(10)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    yield c
    c.close()


def _text(rows) -> str:
    return json.dumps(rows)


def test_the_cluster_gives_this_processes_rows(cluster, cli):
    serial = hc.sweep("three_users_avg", VARY, boundary="svo.mass_kg", jobs=1)
    remote = hc.sweep("three_users_avg", VARY, boundary="svo.mass_kg", scheduler=cluster.address)
    assert _text(remote.rows) == _text(serial.rows)
    assert remote.summary["executor"] == f"dask {cluster.address}" and remote.summary["jobs"] is None
    args = ["--vary", "svo.mass_kg=0.06,0.08,0.1,0.12", "--vary", "scheme=traditional,averaged"]
    proc = cli("sweep", "three_users_avg.yaml", *args, "--boundary", "svo.mass_kg", "--scheduler", cluster.address)
    assert proc.returncode == 0, proc.stderr
    proc = cli(
        "sweep", "three_users_avg.yaml", *args, "--boundary", "svo.mass_kg", "--scheduler", cluster.address, "--json"
    )
    assert _text(json.loads(proc.stdout)["rows"]) == _text(serial.rows)


def test_a_worker_that_dies_mid_sweep_costs_no_point(cluster):
    """SIGKILL one worker once the first point is back: the cluster retries its tasks elsewhere."""
    cfg = hc.load_config("scaling", {"users": {"count": 4}, "duration_s": 30})
    vary = {"svo.mass_kg": [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]}
    serial = hc.sweep(cfg, vary, method="simulate", jobs=1)
    victim = cluster.worker_pids()[0]

    def kill_once(done: int, total: int, row: dict) -> None:
        if done == 1:
            os.kill(victim, signal.SIGKILL)

    remote = hc.sweep(cfg, vary, method="simulate", scheduler=cluster.address, on_point=kill_once)
    assert _text(remote.rows) == _text(serial.rows) and not remote.failed
    cluster.client.wait_for_workers(2, timeout=60)  # the nanny restarted it
    assert victim not in cluster.worker_pids()


def test_a_lockstep_point_runs_its_peers_on_the_worker(cluster):
    cfg = hc.load_config("scaling", {"users": {"count": 2}, "duration_s": 0.5})
    vary = {"scheme": ["traditional", "averaged"]}
    remote = hc.sweep(cfg, vary, method="lockstep", scheduler=cluster.address)
    local = hc.sweep(cfg, vary, method="lockstep", jobs=1)
    for r, s in zip(remote.rows, local.rows, strict=True):
        assert r["exit_status"] == 0 and r["reference_max_error_m"] == 0.0, r
        assert {k: v for k, v in r.items() if k != "wall_s"} == {k: v for k, v in s.items() if k != "wall_s"}


def test_ctrl_c_cancels_the_outstanding_tasks(cluster):
    cfg = hc.load_config("scaling", {"users": {"count": 4}, "duration_s": 20})
    vary = {"svo.mass_kg": [0.2 + 0.05 * i for i in range(12)]}

    def interrupt(done: int, total: int, row: dict) -> None:
        raise KeyboardInterrupt

    with pytest.raises(hc.Interrupted) as caught:
        hc.sweep(cfg, vary, method="simulate", scheduler=cluster.address, on_point=interrupt)
    assert caught.value.result.summary["interrupted"] is True and len(caught.value.result.rows) == 1

    def tasks() -> int:
        return cluster.client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))

    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and tasks():
        time.sleep(0.2)
    assert tasks() == 0


def test_a_point_whose_worker_dies_too_often_is_reported(tmp_path):
    """With the cluster's allowed-failures at 0, the point running on a killed worker is reported as
    KilledWorker on its own row; every other point completes."""
    c = Cluster(tmp_path, env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"})
    try:
        cfg = hc.load_config("scaling", {"users": {"count": 4}, "duration_s": 30})
        vary = {"svo.mass_kg": [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]}
        victim = c.worker_pids()[0]

        def kill_once(done: int, total: int, row: dict) -> None:
            if done == 1:
                os.kill(victim, signal.SIGKILL)

        remote = hc.sweep(cfg, vary, method="simulate", scheduler=c.address, on_point=kill_once)
    finally:
        c.close()
    assert remote.failed and all("KilledWorker" in r["point_error"] for r in remote.failed)
    assert len(remote.rows) == 6 and all(r.get("stable") is True for r in remote.rows if not r.get("point_error"))


def _sweep_on(address: str, capsys) -> tuple[int, str]:
    """``orchestrator sweep … --scheduler address`` in this process: (exit status, its stderr)."""
    from haptic_coop.orchestrator.cli.main import main

    status = main(["sweep", "three_users_avg.yaml", "--vary", "svo.mass_kg=0.1,0.2", "--scheduler", address])
    return status, capsys.readouterr().err


def test_a_scheduler_that_does_not_answer_is_one_line_and_exit_2(capsys, monkeypatch):
    """In this process, with the wait cut to 1 s (the command's own path is the first test's)."""
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1.0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there once closed
    address = f"tcp://127.0.0.1:{port}"
    start = time.monotonic()
    status, err = _sweep_on(address, capsys)
    assert time.monotonic() - start < 1 + 5
    assert status == 2, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith(f"orchestrator sweep: error: --scheduler {address}: no Dask scheduler answers there")
    assert "Traceback" not in err


def test_a_cluster_without_workers_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(executors, "CONNECT_TIMEOUT_S", 1.0)
    c = Cluster(tmp_path, workers=0)
    try:
        status, err = _sweep_on(c.address, capsys)
    finally:
        c.close()
    assert status == 2, err
    line = err.strip().splitlines()[-1]
    assert line == f"orchestrator sweep: error: --scheduler {c.address}: the cluster has no workers " + (
        "(none joined within 1 s)"
    )
