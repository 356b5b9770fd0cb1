"""docs/examples/observe.py, a lab's own observer of a run (docs/wire.md), against the real wire.

* A real lockstep run (three_users_avg, 3-step links, so the peers send batches): the observer,
  started from the line ``orchestrator run`` prints before its peers start, reports states that
  are the run's trace.npz bit for bit (x_copy and v_copy at that step and sender), and its missed
  count is the number of steps it did not see.
* A stream made here with the project's codec (single states, batches, version 3, gaps, a flipped
  bit, another version, another run, a step again): every valid state read as it was encoded,
  every gap counted, the rest rejected.

Either fails if the wire changes under the example (a field moved, the checksum, the batch tag).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import msgpack
import numpy as np
import pytest
from _runhelp import CONFIGS

from haptic_coop.network import auth
from haptic_coop.network.transport import free_port, loopback_endpoint, open_session, state_publisher
from haptic_coop.network.wire import control as proto
from haptic_coop.network.wire import keys
from haptic_coop.network.wire.codec import encode_batch, encode_state, encode_vector
from haptic_coop.network.wire.timebase import now_ns

pytestmark = pytest.mark.processes

OBSERVER = Path(CONFIGS).parent / "docs" / "examples" / "observe.py"
ANNOUNCE = re.compile(r"run (\S+): orchestrator on (.+); credentials (.+)")
N_STEPS = 1500


def _observer(tmp_path: Path, run_id: str, endpoints: str, credentials: str) -> tuple[subprocess.Popen, Path, Path]:
    """observe.py in a subprocess, its output to a file (no pipe to fill), what it saw to a JSON file."""
    seen, log = tmp_path / "observed.json", tmp_path / "observer.txt"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, str(OBSERVER), run_id, endpoints, credentials, "--json", str(seen), "--timeout", "60"],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    return proc, seen, log


def test_the_observer_sees_what_the_peers_recorded(tmp_path):
    out = tmp_path / "run"
    run = subprocess.Popen(
        [
            *(sys.executable, "-m", "haptic_coop.orchestrator", "run", str(Path(CONFIGS) / "three_users_avg.yaml")),
            *("--clock", "lockstep", "--out", str(out), "--no-plots"),
            *("--set", f"duration_s={N_STEPS / 1000}", "--set", "network.delay_ms=3"),
            *("--set", "security.mode=tls"),  # its own certificate (the other test: the usrpwd pair)
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert run.stderr is not None
    said = []
    for line in run.stderr:  # the announcement comes before any peer is launched
        said.append(line)
        found = ANNOUNCE.fullmatch(line.strip())
        if found:
            break
    assert found, f"no announcement: {''.join(said)}"
    run_id, endpoints, credentials = found.groups()
    assert Path(credentials).name == "observer.json" and endpoints.startswith("tls/"), line
    observer, seen_file, log = _observer(tmp_path, run_id, endpoints, credentials)
    rest = threading.Thread(target=lambda: said.extend(run.stderr), daemon=True)  # so the pipe never fills
    rest.start()
    try:
        assert run.wait(timeout=90) == 0, "".join(said)
        assert observer.wait(timeout=30) == 0, log.read_text()
    finally:
        for proc in (run, observer):
            if proc.poll() is None:
                proc.kill()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run_id"] == run_id and summary["orchestrator_endpoints"] == endpoints.split(", ")
    assert all(p["batches_sent"] > 0 for p in summary["peers"])  # batches crossed the wire
    assert not Path(credentials).exists()  # removed at the end of the run
    observed = json.loads(seen_file.read_text())
    assert observed["exit"] is True and observed["rejected"] == 0, log.read_text()
    assert sorted(observed["states"]) == ["0", "1", "2"], log.read_text()
    with np.load(out / "trace.npz") as trace:
        x_copy, v_copy = trace["x_copy"], trace["v_copy"]
    assert x_copy.shape == (N_STEPS + 1, 3)
    for sender, rows in observed["states"].items():
        i = int(sender)
        steps = np.array([r[0] for r in rows])
        assert np.all(np.diff(steps) > 0) and steps[-1] == N_STEPS, steps
        assert len(steps) > N_STEPS // 2, f"peer {i}: the observer came late ({steps[0]})"
        assert np.array([r[1] for r in rows]).tobytes() == x_copy[steps, i].tobytes(), f"x_copy of peer {i}"
        assert np.array([r[2] for r in rows]).tobytes() == v_copy[steps, i].tobytes(), f"v_copy of peer {i}"
        assert observed["missed"][sender] == N_STEPS + 1 - len(steps)


def _sealed(fields: list) -> bytes:
    body = msgpack.packb(fields)
    return body + zlib.crc32(body).to_bytes(4, "little")


def _wait_matching(publishers, observer: subprocess.Popen, log: Path) -> None:
    """Until the observer's subscribers have reached this session (a put before that reaches nobody)."""
    deadline = time.monotonic() + 30
    while not all(p.matching_status.matching for p in publishers):
        assert observer.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.01)


def test_the_observer_reads_every_form_and_counts_what_it_missed(tmp_path):
    run_id = "observer-test"
    credentials = auth.write_file(auth.generate(), tmp_path / "credentials")
    endpoint = loopback_endpoint(free_port())
    session = open_session(None, listen=[endpoint], role="orchestrator", credentials_file=str(credentials))
    observer, seen_file, log = _observer(tmp_path, run_id, endpoint, str(credentials))
    sent: dict[str, list] = {"0": [], "1": [], "2": []}

    def state(i: int, k: int) -> bytes:
        x, v = k / 3 - 0.1 * i, -1.0 / (k + 7)
        sent[str(i)].append([k, x, v])
        return encode_state(run_id, i, k, x, v, now_ns())

    def vector(k: int) -> bytes:
        values = [k + j / 7 for j in range(6)]  # 3 receivers, a pair each
        sent["2"].append([k, *values])
        return encode_vector(run_id, 2, k, values, now_ns())

    try:
        pubs = [state_publisher(session, keys.svo_state(run_id, i)) for i in range(3)]
        exit_pub = session.declare_publisher(keys.control(run_id, "exit"))
        _wait_matching([*pubs, exit_pub], observer, log)
        for k in (0, 1, 2, 5, 6, 7, 8, 9):  # one by one; 3 and 4 never sent
            pubs[0].put(state(0, k))
        pubs[1].put(encode_batch([state(1, k) for k in range(5)]))
        pubs[1].put(encode_batch([state(1, k) for k in (7, 8, 9)]))  # 5 and 6 never sent
        for k in (0, 2, 3):  # version 3; 1 never sent
            pubs[2].put(vector(k))
        flipped = bytearray(encode_state(run_id, 0, 10, 0.5, 0.0, 1))
        flipped[12] ^= 0x10
        for bad in (
            bytes(flipped),  # the CRC-32 catches it
            _sealed([4, run_id, 0, 10, 0.5, 0.0, 1]),  # another version
            encode_state("another-run", 0, 10, 0.5, 0.0, 1),
            encode_state(run_id, 0, 2, 0.5, 0.0, 1),  # step 2 again
        ):
            pubs[0].put(bad)
        # Each subscriber's callback runs on a thread of its own in zenoh-python, so ctl/exit may
        # overtake the states' callbacks: it goes once the last state (step 2 again) was taken.
        deadline = time.monotonic() + 30
        while "step 2 after step 9" not in log.read_text():
            assert observer.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.01)
        exit_pub.put(proto.exit_message())
        assert observer.wait(timeout=30) == 0, log.read_text()
    finally:
        if observer.poll() is None:
            observer.kill()
        session.close()
    observed = json.loads(seen_file.read_text())
    assert observed["states"] == sent, log.read_text()
    assert observed["missed"] == {"0": 2, "1": 2, "2": 1}
    assert observed["rejected"] == 4 and observed["exit"] is True, log.read_text()
