"""The control protocol's exact schemas, the config digest and the run's credentials file (no processes).

Every parser must refuse a field too many as firmly as one missing, so that nothing but the
protocol's own messages can steer a process; the digest must name a config exactly (one
changed value, another digest; a JSON round trip, the same); the credentials file is
created 0600 and refused when others can read it.
"""

from __future__ import annotations

import json
import os
import stat

import msgpack
import numpy as np
import pytest
from _runhelp import config

from haptic_coop.network import auth
from haptic_coop.network.transport import session_config
from haptic_coop.network.wire import control as proto

N = 3


def _status(**over) -> bytes:
    body = dict(
        index=1,
        phase="running",
        pid=7,
        step=5,
        n_steps=10,
        misses=0,
        sent=5,
        received=10,
        seen=[0, 2],
        gone=[],
        dropped={},
        x_copy=0.0125,
        v_copy=-0.5,
    )
    body.update(over)
    return proto.status_message(digest="d" * 32, **body)


def test_a_status_is_exactly_its_fields():
    key = "haptic/r/status/1"
    assert proto.parse_status(key, _status(), N, "d" * 32)["step"] == 5
    assert proto.parse_status(key, _status(waiting_for=[2], late_us_max=3.5, error=None), N)["waiting_for"] == [2]
    body = json.loads(_status())
    for bad, reason in [
        ({**body, "extra": 1}, "unexpected_field"),
        ({k: v for k, v in body.items() if k != "pid"}, "missing_field"),
        ({**body, "step": 11}, "bad_field"),  # past n_steps
        ({**body, "seen": [0, 5]}, "bad_field"),  # no peer 5
        ({**body, "dropped": {"7": 3}}, "bad_field"),
        ({**body, "dropped": {"0": -1}}, "bad_field"),
        ({**body, "step": True}, "bad_field"),
        ({**body, "phase": "finished"}, "bad_phase"),
        ({**body, "index": 2}, "index_not_key"),
        ({k: v for k, v in body.items() if k != "x_copy"}, "missing_field"),
        ({**body, "x_copy": "0.1"}, "bad_field"),
        ({**body, "v_copy": True}, "bad_field"),
        ({**body, "x_copy": 1e999}, "bad_field"),  # json.dumps writes Infinity; a peer never does
    ]:
        with pytest.raises(proto.ProtocolError) as e:
            proto.parse_status(key, json.dumps(bad).encode(), N)
        assert e.value.reason == reason, bad
    with pytest.raises(proto.ProtocolError) as e:
        proto.parse_status(key, _status(), N, "e" * 32)
    assert e.value.reason == "wrong_digest"


def test_a_status_carries_the_copy_state_or_null():
    key = "haptic/r/status/1"
    body = proto.parse_status(key, _status(), N)
    assert (body["x_copy"], body["v_copy"]) == (0.0125, -0.5)  # x_O [m], ẋ_O [m/s], exactly
    assert proto.parse_status(key, _status(x_copy=3, v_copy=0), N)["x_copy"] == 3  # a JSON integer is a number
    for none in (None, float("nan"), float("inf")):  # no state (not joined, left) or not finite: null
        payload = _status(x_copy=none, v_copy=none)
        assert b"NaN" not in payload and b"Infinity" not in payload
        body = proto.parse_status(key, payload, N)
        assert body["x_copy"] is None and body["v_copy"] is None
    with pytest.raises(TypeError):  # the builder demands the copy state: no status goes without it
        proto.status_message(**{k: v for k, v in json.loads(_status()).items() if k != "x_copy"})


@pytest.mark.parametrize(
    "parse,payload",
    [
        (lambda p: proto.parse_start(p, 10**18), b'{"start_ns": 1000000000000000000, "peer": 1}'),
        (lambda p: proto.parse_gone(p, N, 0), b'{"peer": 1, "last_step": 3, "from_me": true}'),
        (lambda p: proto.parse_gone(p, N, 0), b'{"peer": 1}'),
        (proto.parse_empty, b'{"peer": "1"}'),  # the forged ctl/stop
        (lambda p: proto.parse_join("haptic/r/join/1", p, N), b'{"index": 1, "digest": "x"}'),
        (proto.parse_join_reply, b'{"accepted": "yes", "reason": null}'),
    ],
)
def test_control_messages_with_other_fields_are_refused(parse, payload):
    with pytest.raises(proto.ProtocolError):
        parse(payload)


def test_join_round_trip_and_key():
    msg = proto.join_message(2, "a" * 32, 99, "f" * 32, "host")
    j = proto.parse_join("haptic/r/join/2", msg, N)
    assert j == proto.Join(2, "a" * 32, 99, "f" * 32, "host")
    with pytest.raises(proto.ProtocolError):
        proto.parse_join("haptic/r/join/1", msg, N)  # another index than its key's
    assert proto.parse_join_reply(proto.join_reply(False, "taken")) == (False, "taken")


def _trace(index=1, steps=4, **stats_over) -> bytes:
    stats = {name: (types[0]() if types[0] is not type(None) else None) for name, types in proto.TRACE_STATS.items()}
    stats.update(index=index, steps=steps, n_steps=steps, rows_sent=steps + 1, config_digest="d" * 32, **stats_over)
    return proto.trace_message(stats, [], {"repeated": 2}, {})


def test_a_trace_is_exactly_its_fields_for_its_index():
    t = proto.parse_trace(_trace(dropped={"2": 40}), 1, N)
    assert t.stats["steps"] == 4 and t.rejected == {"repeated": 2} and t.arrays == {}
    with pytest.raises(proto.ProtocolError):
        proto.parse_trace(_trace(index=2), 1, N)  # peer 2's trace served as peer 1's
    for mutate in (
        lambda b: b["stats"].update(extra=1),
        lambda b: b["stats"].pop("config_digest"),
        lambda b: b["stats"].update(steps="4"),
        lambda b: b["stats"].update(steps=9),  # more steps than planned
        lambda b: b["stats"].update(dropped={"9": 1}),  # no peer 9
        lambda b: b.update(arrays={"x_copy": 1}),  # the rows never come this way
        lambda b: b.update(more={}),
        lambda b: b["rejected"].update(repeated="2"),
    ):
        bad = msgpack.unpackb(_trace(), raw=False)
        mutate(bad)
        with pytest.raises(proto.ProtocolError):
            proto.parse_trace(msgpack.packb(bad), 1, N)
    with pytest.raises(ValueError):
        proto.trace_message({"index": 1}, [], {}, {})  # the builder holds to the same schema


def test_the_config_digest_names_a_config_exactly():
    cfg = config("three_users_avg.yaml")
    d = proto.config_digest(cfg)
    assert len(d) == 32 and d == proto.config_digest(json.loads(json.dumps(cfg)))  # as a peer receives it
    other = json.loads(json.dumps(cfg))
    other["svo"]["mass_kg"] = 0.5
    assert proto.config_digest(other) != d
    nudged = json.loads(json.dumps(cfg))
    nudged["svo"]["mass_kg"] = np.nextafter(cfg["svo"]["mass_kg"], 1.0)  # one ulp
    assert proto.config_digest(nudged) != d


def test_credentials_file_is_private_and_checked(tmp_path):
    creds = auth.generate()
    assert ":" not in creds.password and len(creds.password) >= 32 and creds.password not in repr(creds)
    p = auth.write_file(creds, tmp_path / "credentials")
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    assert auth.read_file(p) == creds
    with pytest.raises(FileExistsError):
        auth.write_file(auth.generate(), p)  # never over a file someone may have opened
    os.chmod(p, 0o644)
    with pytest.raises(auth.CredentialsError, match="chmod 600"):
        auth.read_file(p)
    bad = tmp_path / "bad"
    bad.write_text("no colon here\n")
    os.chmod(bad, 0o600)
    with pytest.raises(auth.CredentialsError, match="not a credentials file"):
        auth.read_file(bad)
    with pytest.raises(auth.CredentialsError, match="cannot read"):
        auth.read_file(tmp_path / "missing")


def test_session_config_authenticates_and_rides_out_pauses(tmp_path):
    p = auth.write_file(auth.generate(), tmp_path / "credentials")
    conf = session_config({}, listen=[], connect=[], credentials_file=str(p))
    usrpwd = json.loads(conf.get_json("transport/auth/usrpwd"))
    assert usrpwd["user"] == auth.USER and usrpwd["dictionary_file"] == str(p.resolve())
    assert json.loads(conf.get_json("transport/link/tx/lease")) > 12_000  # a 12 s pause loses no link
    plain = session_config({}, listen=[], connect=[])
    assert json.loads(plain.get_json("transport/auth/usrpwd"))["user"] is None


def test_the_tether_writes_a_handed_file_privately_and_removes_it():
    """An ssh peer gets the run's credentials as content in the tether's stdin preamble: the
    tether writes it to a private file (0600, in a 0700 folder), names it in the variable, and
    removes it when the command ends; nothing of it on any command line."""
    import subprocess
    import sys

    child = (
        "import os, stat; p = os.environ['HAPTIC_CREDENTIALS']; "
        "print(p, oct(stat.S_IMODE(os.stat(p).st_mode)), oct(stat.S_IMODE(os.stat(os.path.dirname(p)).st_mode)), "
        "open(p).read().strip(), flush=True)"
    )
    t = subprocess.Popen(
        [sys.executable, "-m", "haptic_coop.peer.process.tether", "--", sys.executable, "-c", child],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
    )
    assert t.stdin is not None and t.stdout is not None
    t.stdin.write(json.dumps({"env": {}, "files": {"HAPTIC_CREDENTIALS": "haptic:pw"}}).encode() + b"\n")
    t.stdin.flush()  # stdin stays open: its end would end the command (what sshd's end does)
    path, mode, folder_mode, content = t.stdout.readline().decode().split()
    assert t.wait(30) == 0
    t.stdin.close()
    assert (mode, folder_mode, content) == ("0o600", "0o700", "haptic:pw")
    assert not os.path.exists(path) and not os.path.exists(os.path.dirname(path))
