"""With real peer processes: garbage on the wire is counted and never
used, two runs at once see nothing of each other, and nothing listens beyond 127.0.0.1
(without hosts, or with local ones, in both topologies; runs in network namespaces, which
listen on the addresses their config names, are checked in test_run_hosts.py)."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import zlib

import msgpack
import numpy as np
import psutil
import pytest
from _runhelp import CONFIGS, assert_no_peer_left, config

from haptic_coop.network.transport import open_session, session_config
from haptic_coop.network.wire import keys
from haptic_coop.network.wire.codec import CHECKSUM_BYTES, VERSION, encode_state
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.engine.endpoints import plan
from haptic_coop.orchestrator.engine.run import execute

pytestmark = pytest.mark.processes

ROOT = os.path.dirname(CONFIGS)


def _sealed(fields) -> bytes:
    """msgpack with a valid checksum trailer, so the codec's field checks are what rejects it."""
    body = msgpack.packb(fields)
    return body + zlib.crc32(body).to_bytes(CHECKSUM_BYTES, "little")


def _garbage(run_id: str, rnd: random.Random) -> list[tuple[str, bytes]]:
    good = encode_state(run_id, 0, 5, 0.01, 0.0, 123)
    # A NaN state past the run's last step: well-formed, but no step it could be used at.
    nan = _sealed([VERSION, run_id, 0, 10**9, float("nan"), 0.0, 1])
    out = []
    for i in (0, 1, 2, 9):
        k = keys.svo_state(run_id, i)
        out += [
            (k, rnd.randbytes(rnd.randrange(0, 300))),
            (k, good[: rnd.randrange(1, len(good))]),  # truncated
            (k, msgpack.packb([VERSION, run_id, 0, 5, 0.01, 0.0, 1])),  # no checksum
            (k, _sealed([VERSION, run_id, "0", 5, 0.01, 0.0, 1])),  # wrong types
            (k, _sealed([VERSION, run_id, 0, 5, 1, 0, 1])),
            (k, _sealed([True, run_id, 0, 5, 0.01, 0.0, 1])),
            (k, msgpack.packb({"x": 1})),
            (k, nan),
            (k, good + b"\x00"),
            (k, encode_state("some-other-run", i % 3, 7, 0.5, 0.0, 1)),  # another run's
            (k, encode_state(run_id, 7, 7, 0.5, 0.0, 1)),  # no such sender
            (k, b""),
        ]
    for what in ("start", "stop", "exit", "gone", "nonsense"):
        k = keys.control(run_id, what)
        out += [(k, rnd.randbytes(rnd.randrange(1, 64)) + b"\xff"), (k, b"[1, 2]"), (k, b'"x"'), (k, b"")]
    out += [
        (keys.control(run_id, "gone"), b'{"peer": "1"}'),
        (keys.control(run_id, "gone"), b'{"peer": 99}'),
        (keys.control(run_id, "start"), b'{"start_ns": "soon"}'),
    ]
    for i in (0, 1, 7):
        out += [
            (keys.status(run_id, i), rnd.randbytes(20)),
            (keys.status(run_id, i), b'{"index": "0"}'),
            (keys.status(run_id, i), b'{"index": 0, "phase": "done"}' if i == 7 else b"[]"),
            (keys.rows(run_id, i), rnd.randbytes(50)),
            (keys.rows(run_id, i), msgpack.packb({"index": i})),
        ]
    return out


def test_garbage_on_the_run_keys_is_counted_and_never_used():
    cfg = config(
        "three_users_avg.yaml",
        "clock=lockstep",
        # the rogue's session (4 authenticated links) must be up well before the end: 20 000 lockstep
        # steps (~4 s; with 8 000 a loaded machine once ended the run before any garbage arrived)
        "duration_s=20.0",
        "network.delay_ms=2",
        "network.jitter_ms=1",
        "network.loss=5",
        "network.seed=5",
    )
    stop = threading.Event()
    sent = [0]

    def rogue(run_id: str, endpoints: list[str], credentials: str) -> None:
        # An insider: it holds the run's credentials (an outsider gets no session at all:
        # tests/test_run_trust.py), so what it sends reaches the peers' parsers.
        rnd = random.Random(1)
        sess = open_session({}, listen=[], connect=endpoints, credentials_file=credentials)
        try:
            pubs = {}
            while not stop.is_set():
                for key, payload in _garbage(run_id, rnd):
                    pub = pubs.get(key) or pubs.setdefault(key, sess.declare_publisher(key))
                    pub.put(payload)
                    sent[0] += 1
                stop.wait(0.01)
        finally:
            sess.close()

    threads = []

    def on_started(group, link):
        # every endpoint (peers do not route for each other): the orchestrator's and each peer's
        eps = list(link.listen) + [
            f"tcp/{c.laddr.ip}:{c.laddr.port}"
            for p in group.peers
            for c in psutil.Process(p.pid).net_connections(kind="tcp")
            if c.status == psutil.CONN_LISTEN
        ]
        t = threading.Thread(target=rogue, args=(link.run_id, eps, link.credentials_file), daemon=True)
        t.start()
        threads.append(t)

    try:
        res = execute(cfg, on_started=on_started)
    finally:
        stop.set()
        for t in threads:
            t.join(10)
    s = res.summary
    assert s["error"] is None and s["exit_status"] == 0, s["error"]
    assert sent[0] > 1000
    assert s["steps"] == 20_000 and s["reference_max_error_m"] == 0.0 and s["used_step_differences"] == 0
    ref = simulate(cfg)
    assert np.array_equal(res.trace.x_copy, ref.x_copy)
    # every peer counted garbage of several kinds, and the orchestrator its share
    for i in range(3):
        rej = s["rejected"].get(str(i), {})
        assert sum(rej.values()) > 0, s["rejected"]
        assert {"foreign_run", "wrong_type", "bad_checksum"} <= set(rej), rej
    assert sum(s.get("orchestrator_rejected", {}).values()) > 0
    assert_no_peer_left(s)


def test_two_runs_at_once_see_nothing_of_each_other(tmp_path):
    runs = [
        ("three_users_avg.yaml", ["network.delay_ms=3", "network.loss=10", "network.seed=2"]),
        ("three_users_trad.yaml", ["network.delay_ms=1", "network.jitter_ms=3", "network.seed=9"]),
    ]
    procs = []
    for k, (name, sets) in enumerate(runs):
        argv = [
            sys.executable,
            "-m",
            "orchestrator",
            "run",
            f"{CONFIGS}/{name}",
            "--clock",
            "lockstep",
            "--out",
            str(tmp_path / f"r{k}"),
            "--no-plots",
            "--json",
            "--set",
            "duration_s=1.5",
        ]
        for o in sets:
            argv += ["--set", o]
        procs.append(subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT))
    outs = [p.communicate(timeout=240) for p in procs]
    summaries = []
    for p, (out, err) in zip(procs, outs, strict=False):
        assert p.returncode == 0, err.decode()[-2000:]
        summaries.append(json.loads(out))
    a, b = summaries
    assert a["run_id"] != b["run_id"]
    pa, pb = ({p["pid"] for p in s["peers"] if p["pid"]} for s in (a, b))
    assert not pa & pb
    for k, ((name, sets), s) in enumerate(zip(runs, summaries, strict=False)):
        cfg = config(name, "clock=lockstep", "duration_s=1.5", *sets)
        x = np.load(tmp_path / f"r{k}" / "trace.npz")["x_copy"]
        assert np.array_equal(x, simulate(cfg).x_copy)  # what the same run alone gives (= reference)
        assert not any("foreign_run" in r for r in s["rejected"].values()), s["rejected"]
        assert_no_peer_left(s)


def _listen_endpoints(conf) -> list[str]:
    return json.loads(conf.get_json("listen/endpoints"))


LOCAL_HOSTS = "hosts=[{launch: local}, {launch: local, port: 0}, {launch: local, address: 127.0.0.1}]"


@pytest.mark.parametrize("overrides", [(), (LOCAL_HOSTS,), (LOCAL_HOSTS, "zenoh.mode=client")])
def test_default_session_configs_listen_on_loopback_only(overrides):
    from haptic_coop.peer.process.main import PeerProcess, build_parser

    peer = PeerProcess(build_parser().parse_args(["--run-id", "r1", "--index", "0", "--connect", "tcp/127.0.0.1:7447"]))
    zc, listen, connect = peer.session_args()
    conf = session_config(zc, listen=listen, connect=connect)
    assert _listen_endpoints(conf) and all(e.startswith("tcp/127.0.0.1:") for e in _listen_endpoints(conf))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    cfg = config("three_users_avg.yaml", *overrides)
    endpoints = plan(cfg)
    conf = session_config(cfg.get("zenoh"), listen=endpoints.orchestrator, role="orchestrator")
    assert _listen_endpoints(conf) and all(e.startswith("tcp/127.0.0.1:") for e in _listen_endpoints(conf))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    for p in endpoints.peers:  # what every launched peer is told (a client: nothing)
        conf = session_config(cfg.get("zenoh"), listen=p.listen, connect=p.connect)
        assert all(e.startswith("tcp/127.0.0.1:") for e in _listen_endpoints(conf) + p.connect)
        assert bool(_listen_endpoints(conf)) == (cfg["zenoh"]["mode"] == "peer")


@pytest.mark.parametrize("overrides", [(), (LOCAL_HOSTS, "zenoh.mode=client")])
def test_running_peers_listen_only_on_loopback(overrides):
    cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=1.0", *overrides)
    seen: dict[int, list] = {}

    def on_started(group, link):
        for p in group.peers:
            conns = psutil.Process(p.pid).net_connections(kind="inet")
            seen[p.index] = [(c.type, c.laddr, c.status) for c in conns]
        seen[-1] = [
            (c.type, c.laddr, c.status)
            for c in psutil.Process().net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN
        ]

    res = execute(cfg, on_started=on_started)
    assert res.summary["error"] is None
    assert len(seen) == 4
    import socket

    for who, conns in seen.items():
        listening = [c for c in conns if c[2] == psutil.CONN_LISTEN]
        if who >= 0:  # a peer listens in the peer topology; a client (to the orchestrator's router) nowhere
            assert bool(listening) == (cfg["zenoh"]["mode"] == "peer"), (who, listening)
        for typ, laddr, status in conns:
            if status == psutil.CONN_LISTEN or typ == socket.SOCK_DGRAM:
                assert laddr.ip in ("127.0.0.1", "::1"), (who, typ, laddr, status)
