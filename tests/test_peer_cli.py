"""``peer`` by hand: bad values end at once with exit status 2 and one line; no orchestrator, one line and 1."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
from _runhelp import config

from network.wire.control import PeerExit

pytestmark = pytest.mark.processes


def _peer(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "peer", "--run-id", "r1", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0", "soon"])
def test_a_timeout_must_be_finite_and_positive(value):
    p = _peer("--index", "0", "--join-timeout", value, timeout=20)
    assert p.returncode == PeerExit.USAGE, p.stderr
    assert p.stderr.strip().count("\n") == 0 and "--join-timeout" in p.stderr and "Traceback" not in p.stderr


@pytest.fixture
def cfg_file(tmp_path):
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(config("three_users_avg.yaml")))
    return path


@pytest.mark.parametrize(
    "args,says",
    [
        (["--index", "5"], "--index must be in 0 … 2 (the config has 3 users), got 5"),
        (["--index", "-1"], "--index must be >= 0"),
        (["--index", "0", "--credentials", "/no/such/file"], "--credentials /no/such/file: cannot read it"),
    ],
)
def test_a_bad_value_is_one_line_and_status_2(cfg_file, args, says):
    p = _peer("--config", str(cfg_file), *args, timeout=20)
    assert p.returncode == PeerExit.USAGE, (p.returncode, p.stderr)
    assert p.stderr.strip().count("\n") == 0 and says in p.stderr, p.stderr


def test_without_an_orchestrator_it_says_so(cfg_file):
    p = _peer("--index", "0", "--config", str(cfg_file), "--join-timeout", "1.5", timeout=30)
    assert p.returncode == PeerExit.ERROR, p.stderr
    assert p.stderr.strip().count("\n") == 0, p.stderr
    assert "peer 0: error:" in p.stderr and "cannot reach the orchestrator" in p.stderr and "credentials" in p.stderr


# A shutdown that hangs (here: a handler that never returns; in life a session close or a lock
# held when SIGTERM came) still ends the process: the watchdog is armed by the signal itself.
HANGING_SHUTDOWN = """
import signal, sys, time
from peer.process import main
main.EXIT_GRACE_S = 0.5
signal.signal(signal.SIGTERM, main._terminate)
print("ready", flush=True)
try:
    time.sleep(60)
except SystemExit:
    print("leaving", flush=True)
    time.sleep(60)
"""


def test_a_peer_told_to_go_is_gone_within_the_grace_even_if_its_shutdown_hangs():
    p = subprocess.Popen(
        [sys.executable, "-c", HANGING_SHUTDOWN], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert p.stdout is not None and p.stdout.readline() == "ready\n"
    p.send_signal(signal.SIGTERM)
    try:
        rc = p.wait(20)  # the hang itself is 60 s
    finally:
        p.kill()
    out, err = p.communicate()
    assert "leaving" in out  # the orderly path ran, and then hung
    lines = HANGING_SHUTDOWN.splitlines()
    hang_line = len(lines) - lines[::-1].index("    time.sleep(60)")  # the second sleep's line number
    assert rc == 1 and "Timeout" in err and f"line {hang_line} in <module>" in err  # faulthandler: where, then _exit(1)
