"""Per-process identity over mutual TLS (network.identity, network.access), on live sockets on 127.0.0.1.

* A certificate the run's authority did not sign, or one that has expired, gets no link to a
  run's session; a valid one does (so the test can fail).
* A holder of peer 1's valid certificate who speaks as peer 2 (its states, status, rows,
  liveliness token, trace queryable, join) or as the orchestrator (ctl/*) reaches nobody:
  the receiving session drops it; what it says as peer 1 does arrive.
* The files: 0600, one per process, the key never in a repr; a peer handed another's
  identity, or tcp/ endpoints with one, is told so in one line.
* The mode: tls as soon as anything of the run is beyond the loopback.
"""

from __future__ import annotations

import datetime
import stat
import time
from pathlib import Path

import pytest
import zenoh
from _runhelp import config
from cryptography import x509

from haptic_coop.network import access, identity
from haptic_coop.network.auth import LOOPBACK_SECURITY, CredentialsError
from haptic_coop.network.transport import free_port, open_session, secret_options
from haptic_coop.network.wire import keys
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.engine.secrets import IDENTITY_DIR, RunSecrets

RUN = "idtest"
NODES = [identity.node_name(i) for i in range(3)]


@pytest.fixture(scope="module")
def authority():
    return identity.Authority.create(run_id=RUN)


def _file(tmp: Path, ident: identity.Identity, name: str | None = None) -> str:
    return str(identity.write_file(ident, tmp / f"{name or ident.common_name}.json"))


def _wait_links(session, n: int, timeout_s: float = 3.0) -> int:
    deadline = time.monotonic() + timeout_s
    while len(list(session.info.peers_zid())) < n and time.monotonic() < deadline:
        time.sleep(0.02)
    return len(list(session.info.peers_zid()))


@pytest.fixture
def hub(authority, tmp_path):
    """The run's orchestrator session (its identity, the run's policy), listening on tls/127.0.0.1."""
    policy = access.policy(RUN, NODES)
    path = _file(tmp_path, authority.issue(identity.ORCHESTRATOR, access_control=policy))
    ep = f"tls/127.0.0.1:{free_port()}"
    with open_session({}, listen=[ep], role="orchestrator", credentials_file=path) as s:
        yield s, ep, policy


def test_a_foreign_or_expired_certificate_gets_no_link(authority, hub, tmp_path):
    session, ep, policy = hub
    past = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(days=3)
    cases = {
        "valid": authority.issue("peer-1", access_control=policy),
        "foreign": identity.Authority.create(run_id=RUN).issue("peer-1", access_control=policy),
        "expired": authority.issue("peer-1", access_control=policy, now=past, valid_for=datetime.timedelta(days=1)),
    }
    links = {}
    for name, ident in cases.items():
        with open_session({}, listen=[], connect=[ep], credentials_file=_file(tmp_path, ident, name)) as s:
            links[name] = _wait_links(s, 1, timeout_s=3.0 if name == "valid" else 0.6)  # a valid one: ~50 ms
    assert links == {"valid": 1, "foreign": 0, "expired": 0}
    with open_session({}, listen=[], connect=[ep.replace("tls/", "tcp/")]) as plain:  # no TLS at all
        assert _wait_links(plain, 1, timeout_s=0.5) == 0


def test_a_holder_of_peer_1s_certificate_cannot_speak_as_anyone_else(authority, hub, tmp_path):
    session, ep, policy = hub
    heard: list[str] = []
    for key in (keys.svo_state(RUN), keys.status(RUN), keys.rows(RUN), keys.control(RUN)):
        session.declare_subscriber(key, lambda s: heard.append(str(s.key_expr)))
    tokens: list[str] = []
    alive = zenoh.SampleKind.PUT  # a token's undeclaration arrives too, as a DELETE
    session.liveliness().declare_subscriber(
        keys.alive(RUN), lambda s: tokens.append(str(s.key_expr)) if s.kind == alive else None
    )
    joins: list[str] = []
    session.declare_queryable(keys.join(RUN), lambda q: (joins.append(str(q.key_expr)), q.reply(q.key_expr, b"ok")))
    forger_file = _file(tmp_path, authority.issue("peer-1", access_control=policy), "forger")
    with open_session({}, listen=[], connect=[ep], credentials_file=forger_file) as forger:
        assert _wait_links(forger, 1) == 1
        time.sleep(0.3)  # the hub's declarations reach the forger
        as_2 = [keys.svo_state(RUN, 2), keys.status(RUN, 2), keys.rows(RUN, 2), keys.control(RUN, "stop")]
        for _ in range(20):
            for key in as_2:
                forger.put(key, b"forged")
        token_2 = forger.liveliness().declare_token(keys.alive(RUN, 2))
        trace_2 = forger.declare_queryable(keys.trace(RUN, 2), lambda q: q.reply(q.key_expr, b"fake"))
        join_2 = list(forger.get(keys.join(RUN, 2), timeout=0.5))
        forger.put(keys.svo_state(RUN, 1), b"as itself")  # what it may say: it arrives (the test can fail)
        token_1 = forger.liveliness().declare_token(keys.alive(RUN, 1))
        join_1 = [r for r in forger.get(keys.join(RUN, 1), timeout=1.0) if r.ok is not None]
        observer_file = _file(tmp_path, authority.issue(identity.OBSERVER, access_control=policy))
        with open_session({}, listen=[], connect=[ep], credentials_file=observer_file) as observer:
            assert _wait_links(observer, 1) == 1
            time.sleep(0.3)
            observer.put(keys.svo_state(RUN, 0), b"an observer only listens")
            time.sleep(0.5)
        replies = [r for r in session.get(keys.trace(RUN, 2), timeout=0.5) if r.ok is not None]
        token_2.undeclare(), token_1.undeclare(), trace_2.undeclare()
    assert heard == [keys.svo_state(RUN, 1)], heard
    assert tokens == [keys.alive(RUN, 1)], tokens
    assert replies == [] and [r for r in join_2 if r.ok is not None] == []
    assert joins == [keys.join(RUN, 1)] and len(join_1) == 1


def test_identity_files_are_private_and_name_their_holder(authority, tmp_path):
    ident = authority.issue("peer-2", addresses=["10.200.1.2"], access_control=access.policy(RUN, NODES))
    path = Path(_file(tmp_path, ident))
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert "PRIVATE" not in repr(ident) and "hidden" in repr(ident)
    back = identity.read_file(path)
    assert back == ident
    cert = x509.load_pem_x509_certificate(back.certificate.encode())
    ca = x509.load_pem_x509_certificate(back.ca_certificate.encode())
    cert.verify_directly_issued_by(ca)  # raises if another key signed it
    assert cert.subject.rfc4514_string() == "CN=peer-2"
    sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(a) for a in sans.get_values_for_type(x509.IPAddress)] == ["10.200.1.2"]
    identity.check_holder(path, 2)
    with pytest.raises(CredentialsError, match="the identity of peer-2, not of node 1"):
        identity.check_holder(path, 1)
    with pytest.raises(CredentialsError, match="takes tls/ endpoints, got tcp/127.0.0.1:7447"):
        secret_options(str(path), endpoints=["tcp/127.0.0.1:7447"])
    path.chmod(0o644)
    with pytest.raises(CredentialsError, match="readable by other users"):
        identity.read_file(path)


def test_a_run_writes_one_identity_per_process_and_removes_them(tmp_path):
    nodes = ["peer-0", "peer-1", "server-2"]
    secrets = RunSecrets(mode="tls", run_id=RUN, run_dir=tmp_path, nodes=nodes)
    folder = tmp_path / IDENTITY_DIR
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"{n}.json" for n in [*nodes, "orchestrator", "observer"])
    keys_seen = {identity.read_file(p).private_key for p in folder.iterdir()}
    assert len(keys_seen) == 5  # every process its own key
    assert secrets.handover(2)["path"] == str(folder / "server-2.json")
    assert secrets.observer_file == folder / "observer.json"
    secrets.remove()
    assert not folder.exists()
    usrpwd = RunSecrets(mode="usrpwd", run_id=RUN, run_dir=tmp_path, nodes=nodes)
    assert usrpwd.handover(0) == usrpwd.handover(2) and usrpwd.orchestrator_file == tmp_path / "credentials"
    usrpwd.remove()
    assert RunSecrets(mode="none", run_id=RUN, run_dir=tmp_path, nodes=nodes).handover(0) is None
    assert list(tmp_path.iterdir()) == []


def test_tls_is_the_mode_once_anything_is_beyond_the_loopback():
    assert config("three_users_avg.yaml")["security"]["mode"] == LOOPBACK_SECURITY
    assert config("three_users_avg.yaml", 'zenoh.listen=["tls/0.0.0.0:7447"]')["security"]["mode"] == "tls"
    assert config("three_users_avg.yaml", "security.mode=none")["security"]["mode"] == "none"
    with pytest.raises(ConfigError, match=r"zenoh.listen\[0\]: security.mode tls takes tls/ endpoints.*derived"):
        config("three_users_avg.yaml", 'zenoh.listen=["tcp/0.0.0.0:7447"]')
    kept = config("three_users_avg.yaml", 'zenoh.listen=["tcp/0.0.0.0:7447"]', "security.mode=usrpwd")
    assert kept["security"]["mode"] == "usrpwd"
