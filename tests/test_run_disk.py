"""A full disk under ``--out`` (a tmpfs of 4 kB, and one of 200 kB), with real peer processes.

The peers never write a file themselves (their output comes through the orchestrator), so
none fails; every result file is written whole or not at all; what does not fit is saved
in a fallback folder; ``--json`` prints the whole summary; one error line names what was
saved where; the exit status is WRITE_FAILED. Needs root (mount), else skipped.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from _runhelp import CONFIGS, assert_no_peer_left, config

from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.exit_status import ExitStatus

pytestmark = pytest.mark.processes

ROOT = os.path.dirname(CONFIGS)


@pytest.fixture
def small_disk(tmp_path, request):
    """A tmpfs of ``request.param`` bytes mounted on a fresh folder; always unmounted."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root to mount a tmpfs")
    mnt = tmp_path / "small"
    mnt.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={request.param}", "tmpfs", str(mnt)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.parametrize("small_disk", ["4k", "200k"], indirect=True)
def test_a_full_disk_loses_nothing(small_disk):
    out = small_disk / "run"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator",
            "run",
            f"{CONFIGS}/three_users_avg.yaml",
            "--clock",
            "lockstep",
            "--set",
            "duration_s=1.0",
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        timeout=120,
        cwd=ROOT,
    )
    err = p.stderr.decode()
    assert p.returncode == ExitStatus.WRITE_FAILED, err[-2000:]
    s = json.loads(p.stdout)  # the whole summary, though the disk had no room for it
    assert s["exit_status"] == ExitStatus.WRITE_FAILED and s["steps"] == 1000 and s["reference_max_error_m"] == 0.0
    assert s["verdict"]["ok"] is True  # the run itself was fine
    assert [q["exit"] for q in s["peers"]] == [0, 0, 0]  # no peer failed for want of a log
    assert [q["steps"] for q in s["peers"]] == [1000, 1000, 1000]
    lines = [line for line in err.splitlines() if line.startswith("orchestrator run: error:")]
    assert len(lines) == 1 and "could not write" in lines[0] and str(out) in lines[0], err
    fallback = Path(tempfile.gettempdir()) / f"haptic-coop-{s['run_id']}"
    try:
        assert f"saved instead in {fallback}" in lines[0]
        w = s["write_error"]
        assert w["fallback"] == str(fallback) and set(w["rescued"]) == set(w["failed"]), w
        for name in w["rescued"]:
            assert (fallback / name).stat().st_size > 0
        for name in w["saved"]:  # written where asked: whole
            assert (out / name).stat().st_size > 0
        if (out / "summary.json").exists():  # it fitted: then it says what did not
            assert json.loads((out / "summary.json").read_text())["write_error"]["failed"] == w["failed"]
        else:
            assert json.loads((fallback / "summary.json").read_text())["exit_status"] == ExitStatus.WRITE_FAILED
        assert not [f for f in out.iterdir() if f.name.endswith(".tmp")]  # no half file left behind
        assert not (out / "credentials").exists()  # the run's secret goes with the run
        assert_no_peer_left(s)
    finally:
        shutil.rmtree(fallback, ignore_errors=True)


def test_outputs_are_as_readable_as_any_file_this_process_makes(tmp_path):
    """Atomic writes go through mkstemp (mode 0600): the result gets the mode open() gives here."""
    from haptic_coop.orchestrator.report.atomic import write_text_atomic

    path = write_text_atomic(tmp_path / "a.json", "{}")
    with open(tmp_path / "b.json", "w"):
        pass
    assert os.stat(path).st_mode & 0o777 == os.stat(tmp_path / "b.json").st_mode & 0o777 != 0o600


@pytest.mark.parametrize("small_disk", ["64k"], indirect=True)
def test_rows_published_while_the_orchestrator_is_away_are_kept(small_disk):
    """The campaign's defect 2: a full disk (the peers' spools fail: their rows go on rows/<i>) and
    an orchestrator stopped past the link lease (2 s here). The rows published while it was away
    are held by each peer and published again when it is back: not one is lost."""
    out = small_disk / "run"
    duration_s, lease = 20.0, '{"transport.link.tx.lease": 2000}'
    sets = ["clock=lockstep", f"duration_s={duration_s}", f"zenoh.options={lease}"]
    argv = [sys.executable, "-m", "haptic_coop.orchestrator", "run", f"{CONFIGS}/three_users_avg.yaml"]
    argv += [*(a for s in sets for a in ("--set", s)), "--out", str(out), "--json", "--no-plots"]
    orch = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    deadline = time.monotonic() + 60
    while len([p for p in psutil.Process(orch.pid).children(recursive=True) if "haptic_coop.peer" in p.cmdline()]) < 3:
        assert time.monotonic() < deadline and orch.poll() is None, "the run did not start"
        time.sleep(0.05)
    time.sleep(1.0)  # joined and running (~4 000 steps/s: 20 000 steps outlast the pause's lease)
    orch.send_signal(signal.SIGSTOP)
    time.sleep(5.0)
    orch.send_signal(signal.SIGCONT)
    stdout, err = orch.communicate(timeout=120)
    s = json.loads(stdout)
    fallback = Path(tempfile.gettempdir()) / f"haptic-coop-{s['run_id']}"
    try:
        assert orch.returncode == ExitStatus.WRITE_FAILED, err.decode()[-2000:]
        assert all(p["orchestrator_absent_s"] > 0.0 for p in s["peers"])  # the links did go
        assert s["verdict"] == {"ok": True, "problems": []}, s["verdict"]
        steps = int(duration_s * 1000)
        assert s["steps"] == steps and [p["steps"] for p in s["peers"]] == [steps] * 3
        x = np.load(fallback / "trace.npz")["x_copy"]
        assert np.array_equal(x, simulate(config("three_users_avg.yaml", *sets)).x_copy)
        assert_no_peer_left(s)
    finally:
        shutil.rmtree(fallback, ignore_errors=True)
