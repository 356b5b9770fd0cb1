"""``peer`` by hand: bad values end at once with exit status 2 and one line; no orchestrator, one line and 1."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from _runhelp import config

from haptic_coop.network.transport import RUNTIME_ENV
from haptic_coop.network.wire.control import PeerExit

pytestmark = pytest.mark.processes


def _peer(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "haptic_coop.peer", "--run-id", "r1", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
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


def _zenoh_threads(env: dict[str, str], cfg_file) -> set[str]:
    """The names of the Zenoh worker threads (``<runtime>-<k>``, from /proc) of a peer waiting, run with ``env``."""
    p = subprocess.Popen(
        [sys.executable, "-m", "haptic_coop.peer", "--run-id", "r1", "--index", "0", "--config", str(cfg_file)]
        + ["--join-timeout", "20"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 20
        names: set[str] = set()
        while time.monotonic() < deadline:  # its session open (the first worker seen), and 1 s more
            time.sleep(0.1)
            if names and deadline - time.monotonic() > 1:
                deadline = time.monotonic() + 1
            for task in os.listdir(f"/proc/{p.pid}/task"):
                with open(f"/proc/{p.pid}/task/{task}/comm") as f:
                    name = f.read().strip()
                if name.rpartition("-")[0] in ("app", "acc", "tx", "rx", "net"):
                    names.add(name)
        return names
    finally:
        p.kill()
        p.wait()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_peer_runs_zenoh_on_the_site_runtime_unless_the_user_says_otherwise(cfg_file):
    env = {k: v for k, v in os.environ.items() if k != RUNTIME_ENV}
    own = _zenoh_threads(env, cfg_file)
    theirs = _zenoh_threads({**env, RUNTIME_ENV: "(app: (worker_threads: 3))"}, cfg_file)
    # SITE_RUNTIME: every runtime handed over to app's two workers (app-2 … would be its blocking pool)
    assert {"app-0", "app-1"} <= own and not any(name.startswith(("tx-", "rx-", "net-", "acc-")) for name in own), own
    assert "net-0" in theirs, theirs  # the user's ZENOH_RUNTIME wins (and hands nothing over)


# A shutdown that hangs (here: a handler that never returns; in life a session close or a lock
# held when SIGTERM came) still ends the process: the watchdog is armed by the signal itself.
HANGING_SHUTDOWN = """
import signal, sys, time
from haptic_coop.peer.process import main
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
