"""A closed run and a verdict that cannot lie, with real peer processes and a forger on 127.0.0.1.

* An outsider (no credentials) can open no session with any of a run's endpoints (the
  orchestrator's and every peer's, found on the live sockets): its forged states, ctl
  messages, statuses, queries and its queryable for trace/1 reach nobody, and the run is
  the reference's, bit for bit. A session with the run's credentials, on the same
  endpoints, does get in (so the test can fail).
* An insider (the credentials, but not the run's code) who forges states, ctl/gone,
  ctl/stop, ctl/exit, "done" statuses or answers trace/1 never gets exit 0 with a wrong or
  truncated result: each case ends non-zero, with the problem named.
* A second claimant of an index, and a peer with another config, are refused and named.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import psutil
import pytest
from _runhelp import CONFIGS, assert_no_peer_left, config

import haptic_coop.orchestrator.engine.run as run_mod
from haptic_coop.network.transport import open_session
from haptic_coop.network.wire import control as proto
from haptic_coop.network.wire import keys
from haptic_coop.network.wire.codec import encode_state
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.orchestrator.exit_status import ExitStatus

pytestmark = pytest.mark.processes

ROOT = os.path.dirname(CONFIGS)


def _endpoints(group, plane) -> list[str]:
    """Every endpoint the run listens on: the orchestrator's, and each peer's live listening socket."""
    eps = list(plane.listen)
    for p in group.peers:
        for c in psutil.Process(p.pid).net_connections(kind="tcp"):
            if c.status == psutil.CONN_LISTEN:
                eps.append(f"tcp/{c.laddr.ip}:{c.laddr.port}")
    return eps


def _publisher(sess, key: str, insider: bool, timeout_s: float = 10.0):
    """A publisher on ``key``; an insider's once a subscriber's declaration has reached its session:
    a put made before that (right after the session opened) reaches nobody, and the forgery would
    be a no-op. An outsider's session reaches no subscriber ever: it publishes at once."""
    pub = sess.declare_publisher(key)
    deadline = time.monotonic() + timeout_s
    while insider and not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.001)
    assert pub.matching_status.matching or not insider, f"no subscriber of {key} reached the forger"
    return pub


def _put_for(pub, payload: bytes, insider: bool, seconds: float = 0.5) -> None:
    """``payload`` every 10 ms for ``seconds`` (once for an outsider): the first subscriber matched does
    not mean every peer's declaration has arrived, and a control message is idempotent."""
    deadline = time.monotonic() + (seconds if insider else 0.0)
    while True:
        pub.put(payload)
        if time.monotonic() >= deadline:
            return
        time.sleep(0.01)


def _forge(sess, run_id: str, n_steps: int, what: str, insider: bool = True) -> None:
    """Publish what a forger would on the run's keys: well-formed, so only authentication or the verdict stops it."""
    if what in ("states", "everything"):
        pub = _publisher(sess, keys.svo_state(run_id, 1), insider)
        for k in range(n_steps + 1):  # every step of sender 1, ahead of the real ones: used, if received
            pub.put(encode_state(run_id, 1, k, 0.5, 0.0, time.time_ns()))
    for name, message in (
        ("gone", lambda: proto.gone_message(1, 0)),
        ("stop", proto.stop_message),
        ("exit", proto.exit_message),
    ):
        if what in (name, "everything"):
            _put_for(_publisher(sess, keys.control(run_id, name), insider), message(), insider)


def _forge_states(sess, plane, run_id: str, n_steps: int, stop: threading.Event, sender: int = 1) -> None:
    """Sender ``sender``'s states just ahead of the run, for as long as it runs: a state that arrives before
    the real one is the one used (the inbox keeps the first), wherever the run is when the forger's
    routes to the peers are up (a one-shot burst could land before them, or after the run)."""
    pub = sess.declare_publisher(keys.svo_state(run_id, sender))
    forged = 0  # every step below this one is forged already: each step once, ahead of the run
    while not stop.is_set():
        now = max([s.get("step") or 0 for s in plane.statuses().values()], default=0)  # every 100 steps
        for k in range(max(forged, now + 100), min(now + 400, n_steps + 1)):
            pub.put(encode_state(run_id, sender, k, 0.5, 0.0, time.time_ns()))
            forged = k + 1
        stop.wait(0.005)


def _forge_done(sess, run_id: str, n: int, n_steps: int, digest: str, stop: threading.Event, skip: int = -1) -> None:
    pubs = {i: sess.declare_publisher(keys.status(run_id, i)) for i in range(n) if i != skip}
    while not stop.is_set():
        for i, pub in pubs.items():
            pub.put(
                proto.status_message(
                    index=i,
                    phase="done",
                    pid=1,
                    step=n_steps,
                    n_steps=n_steps,
                    misses=0,
                    sent=n_steps,
                    received=n_steps,
                    seen=[j for j in range(n) if j != i],
                    gone=[],
                    dropped={},
                    digest=digest,
                    x_copy=0.0,
                    v_copy=0.0,
                )
            )
        stop.wait(0.002)


def _fake_trace(index: int, steps: int, n: int) -> bytes:
    """A well-formed trace reply for peer ``index`` (its stats; the rows travel apart)."""
    stats = {name: (t[0]() if t[0] is not type(None) else None) for name, t in proto.TRACE_STATS.items()}
    stats.update(index=index, steps=steps, n_steps=steps, rows_sent=steps + 1)
    return proto.trace_message(stats, [], {}, {})


def test_an_outsider_gets_no_session_and_changes_nothing():
    cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=2.0")
    seen: dict[str, object] = {}

    def outsider(group, plane) -> None:
        run_id, eps = plane.run_id, _endpoints(group, plane)
        seen["endpoints"] = eps
        with_creds = [open_session({}, listen=[], connect=[ep], credentials_file=plane.credentials_file) for ep in eps]
        without = [open_session({}, listen=[], connect=[ep]) for ep in eps]
        fake = _fake_trace(1, 2000, 3)
        queryables = [s.declare_queryable(keys.trace(run_id, 1), lambda q: q.reply(q.key_expr, fake)) for s in without]
        time.sleep(1.0)
        seen["insider_peers"] = [len(list(s.info.peers_zid())) for s in with_creds]
        seen["outsider_peers"] = [len(list(s.info.peers_zid())) for s in without]
        for s in with_creds:
            s.close()
        for s in without:
            _forge(s, run_id, 2000, "everything", insider=False)
        seen["replies"] = [  # answers from anyone but the outsider's own queryable
            str(r.replier_id.zid)
            for s in without
            for sel in (keys.config(run_id), keys.trace(run_id, "*"), keys.join(run_id, 0))
            for r in s.get(sel, timeout=0.5)
            if r.replier_id is None or str(r.replier_id.zid) != str(s.info.zid())
        ]
        seen["sessions"] = (without, queryables)

    try:
        res = execute(cfg, on_started=outsider)
    finally:
        for s in seen.get("sessions", ([], []))[0]:
            s.close()
    s = res.summary
    assert len(seen["endpoints"]) == 4  # the orchestrator and three peers
    assert all(n >= 1 for n in seen["insider_peers"]), seen  # the credentials do open every endpoint
    assert seen["outsider_peers"] == [0, 0, 0, 0], seen  # without them, none
    assert seen["replies"] == [], seen
    assert s["exit_status"] == 0 and s["error"] is None and s["verdict"] == {"ok": True, "problems": []}
    assert s["steps"] == 2000 and s["reference_max_error_m"] == 0.0
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert s["rejected"] == {} and s["orchestrator_rejected"] == {} and s["intruders"] == []  # nothing got in
    assert_no_peer_left(s)


@contextlib.contextmanager
def _forgers(stop: threading.Event, keep: list) -> Iterator[None]:
    """Around a forged run: then stop the forging threads and close the forger's session (``keep[0]``)
    after undeclaring what it declared (``keep[1:]``)."""
    try:
        yield
    finally:
        stop.set()
        time.sleep(0.05)
        for x in keep[1:]:
            x.undeclare()
        if keep:
            keep[0].close()


@pytest.mark.parametrize(
    "what,status,kind",
    [
        ("states", ExitStatus.INVALID_RESULT, "reference_mismatch"),
        ("gone", ExitStatus.INVALID_RESULT, "dropped_live_peer"),
        ("stop", ExitStatus.RUN_FAILED, None),
        ("exit", None, None),
        ("done", ExitStatus.INVALID_RESULT, "steps_missing"),
        ("trace", ExitStatus.INVALID_RESULT, "intruder"),
    ],
)
def test_an_insider_forgery_is_never_ok(what, status, kind, monkeypatch):
    monkeypatch.setattr(run_mod, "FETCH_WAIT_S", 1.0)  # a forged "done": the real traces are not waited for
    # the forger's session must be up mid-run (lockstep runs up to ~5 000 steps/s); a forged "done" ends it early
    duration = {"done": 20.0, "states": 12.0}.get(what, 10.0)
    cfg = config("three_users_avg.yaml", "clock=lockstep", f"duration_s={duration}")
    n_steps = int(duration * 1000)
    stop = threading.Event()
    keep: list = []

    def insider(group, plane) -> None:
        # peers do not route for each other: a forger must connect to each one it wants to reach
        eps = _endpoints(group, plane)
        sess = open_session({}, listen=[], connect=eps, credentials_file=plane.credentials_file)
        keep.append(sess)
        if what == "done":
            threading.Thread(
                target=_forge_done, args=(sess, plane.run_id, 3, n_steps, plane.digest, stop), daemon=True
            ).start()
        elif what == "states":
            threading.Thread(target=_forge_states, args=(sess, plane, plane.run_id, n_steps, stop), daemon=True).start()
        elif what == "trace":
            fake = _fake_trace(1, n_steps, 3)
            keep.append(sess.declare_queryable(keys.trace(plane.run_id, 1), lambda q: q.reply(q.key_expr, fake)))
        else:
            _forge(sess, plane.run_id, n_steps, what)

    with _forgers(stop, keep):
        res = execute(cfg, on_started=insider)
    s = res.summary
    assert s["exit_status"] != ExitStatus.OK, s
    assert s["error"], s
    if status is not None:
        assert s["exit_status"] == status, (s["exit_status"], s["error"])
    if kind is not None:
        assert kind in [p["kind"] for p in s["verdict"]["problems"]], s["verdict"]
    if what == "trace":  # the forged answer was ignored: the real trace is the reference's
        assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
        assert s["orchestrator_rejected"].get("trace_wrong_replier", 0) >= 1
    if what == "stop":
        assert "stopped early" in s["error"]
    for p in s["peers"]:  # nobody crashed: every peer ended by an exit status of its own
        assert p["exit"] is not None and p["exit"] >= 0, p
    assert_no_peer_left(s)


def _hand_peer(plane, index: int, *extra: str) -> subprocess.Popen:
    argv = [sys.executable, "-m", "haptic_coop.peer", "--run-id", plane.run_id, "--index", str(index)]
    argv += ["--connect", plane.listen[0], "--credentials", plane.credentials_file, "--join-timeout", "60", *extra]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT)


@pytest.mark.parametrize("case", ["duplicate", "other_config"])
def test_a_second_claimant_or_another_config_is_refused_and_named(case, tmp_path):
    cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=1.0")
    procs: list[subprocess.Popen] = []

    def hand_start(group, plane) -> None:
        if case == "duplicate":
            procs.extend(_hand_peer(plane, 2) for _ in range(2))
            return
        other = config("three_users_avg.yaml", "clock=lockstep", "duration_s=1.0", "svo.mass_kg=0.5")
        path = tmp_path / "other.json"
        path.write_text(__import__("json").dumps(other))
        procs.append(_hand_peer(plane, 2, "--config", str(path)))
        procs[0].wait(60)  # refused: it ends by itself
        procs.append(_hand_peer(plane, 2))  # then the right one joins

    try:
        res = execute(cfg, external=[2], join_timeout_s=60.0, on_launched=hand_start)
        outs = [p.communicate(timeout=60)[0].decode() for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    s = res.summary
    refused_rc = [p.returncode for p in procs if p.returncode == proto.PeerExit.REFUSED]
    assert len(refused_rc) == 1, [(p.returncode, o[-300:]) for p, o in zip(procs, outs, strict=True)]
    said = [o for p, o in zip(procs, outs, strict=True) if p.returncode == proto.PeerExit.REFUSED][0]
    assert "peer 2: error: refused by the orchestrator" in said
    assert s["exit_status"] == ExitStatus.INVALID_RESULT, s["error"]
    assert [r["index"] for r in s["refused"]] == [2]
    reason = s["refused"][0]["reason"]
    assert ("is taken by pid" in reason) if case == "duplicate" else ("config digest" in reason), reason
    assert [p["kind"] for p in s["verdict"]["problems"]] == ["refused"]
    assert s["steps"] == 1000 and s["reference_max_error_m"] == 0.0  # the run itself is the model's
    assert_no_peer_left(s)


def test_with_tls_a_holder_of_peer_1s_certificate_cannot_speak_as_peer_2_or_the_orchestrator():
    """Every forgery above, made by a session with peer 1's valid certificate, in peer 2's or the
    orchestrator's name: each receiver's access control drops it, so the run is exact and ok."""
    duration = 8.0
    cfg = config("three_users_avg.yaml", "clock=lockstep", f"duration_s={duration}", "security.mode=tls")
    n_steps = int(duration * 1000)
    stop = threading.Event()
    keep: list = []
    seen: dict[str, int] = {}

    def forger(group, plane) -> None:
        eps = [ep.replace("tcp/", "tls/") for ep in _endpoints(group, plane)]
        peer_1 = os.path.join(os.path.dirname(plane.credentials_file), "peer-1.json")
        sess = open_session({}, listen=[], connect=eps, credentials_file=peer_1)
        keep.append(sess)
        deadline = time.monotonic() + 5.0  # TLS handshakes: the links come some ms after the open
        while len(list(sess.info.peers_zid())) < len(eps) and time.monotonic() < deadline:
            time.sleep(0.01)
        seen["links"] = len(list(sess.info.peers_zid()))
        for name, message in (("gone", lambda: proto.gone_message(2, 0)), ("stop", proto.stop_message)):
            for _ in range(20):
                sess.put(keys.control(plane.run_id, name), message())
        fake = _fake_trace(2, n_steps, 3)
        keep.append(sess.declare_queryable(keys.trace(plane.run_id, 2), lambda q: q.reply(q.key_expr, fake)))
        args = (sess, plane.run_id, 3, n_steps, plane.digest, stop, 1)  # as peer 1 it may say 'done': the verdict's
        threading.Thread(target=_forge_done, args=args, daemon=True).start()
        threading.Thread(target=_forge_states, args=(sess, plane, plane.run_id, n_steps, stop, 2), daemon=True).start()

    with _forgers(stop, keep):
        res = execute(cfg, on_started=forger)
    s = res.summary
    assert seen["links"] == 4, seen  # the forger did reach the orchestrator and the three peers
    assert s["exit_status"] == 0 and s["error"] is None and s["verdict"] == {"ok": True, "problems": []}, s["error"]
    assert s["steps"] == n_steps and s["reference_max_error_m"] == 0.0
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert s["orchestrator_rejected"] == {} and s["intruders"] == []
    assert all(t.startswith("tls/") for t in s["orchestrator_endpoints"])
    assert_no_peer_left(s)
