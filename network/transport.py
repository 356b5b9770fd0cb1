"""One Zenoh session per process, opened from a config's ``zenoh:`` section.

Everything Zenoh-specific the peers and the orchestrator share lives here, spelled out in a
few lines like zenoh-python's examples/z_pub.py:

* the session: its Zenoh mode from the run's topology (``zenoh.mode``, see
  network.wire.topology) and the process's role: ``peer`` topology: every session a Zenoh
  peer; ``client`` topology: the orchestrator's session a router, every user site's a client
  of it (which then listens nowhere). ``listen`` endpoints (default: one
  ``tcp/127.0.0.1:<port>``, so nothing listens beyond the loopback unless the config asks
  for it), ``connect`` endpoints (the orchestrator's, plus any from the config), multicast
  scouting off, and raw ``options`` passed through with ``Config.insert_json5``. Peers
  connect to the orchestrator; in the peer topology gossip scouting (Zenoh's default in
  peer mode) tells them each other's locators, so they mesh directly.
* authentication: with a secret file, either the run's user/password (network.auth: the
  session presents it and accepts only sessions that present it too,
  ``transport/auth/usrpwd``) or the process's own TLS identity (network.identity: mutual TLS
  from the run's authority on ``tls/`` endpoints, and Zenoh's access control on the
  certificates' common names, network.access).
* the link lease: :data:`LEASE_MS` instead of Zenoh's 10 s (``transport/link/tx/lease``;
  the config's ``options`` may set another), so a process paused for less than that (a
  SIGSTOP, a laptop lid, a VM migration) loses no link. A process that dies closes its
  sockets and is noticed at once whatever the lease; only a silent loss (a host gone, a
  cable cut) waits for it.
* the SVO state publisher: express (no batching), priority REAL_TIME, reliable, congestion
  control BLOCK (lockstep must never lose a message in the transport: the only losses are
  the shim's seeded ones).
* a user site's runtime: Zenoh's async runtimes (tx, rx, net, acc, app: six worker threads by
  default) on two worker threads, :data:`SITE_RUNTIME` (``$ZENOH_RUNTIME``, unless the user
  set it). A site sends one small message per step and receives N − 1: its Zenoh work is a
  chain of short wake-ups, cheaper on few threads than handed between six on a host whose
  cores the peers share. Two, not one: a worker can block on a dead neighbour's full queue
  (congestion control BLOCK, until ``wait_before_close``), and with one worker the site's
  keep-alives to everyone else stopped too, so that the orchestrator lost it
  (tests/test_run_hosts.py, a namespace cut off, failed 5 runs in 5). Measured
  (benchmarks/bench_baseline.py ``runtime``, docs/distributed.md).
"""

from __future__ import annotations

import json
import os
import socket
from typing import Any, Iterable, Mapping

import zenoh

from haptic_coop.network import auth, identity
from haptic_coop.network.wire.topology import listens, session_mode

# Zenoh closes a link after this long without hearing from the other side (keep-alives are
# sent every lease/4): 30 s, so that a 12 s pause of the orchestrator or of a peer is
# ridden out (Zenoh's default, 10 s, made every peer of a paused orchestrator give up).
LEASE_MS = 30_000

GOSSIP_AUTOCONNECT = {"peer": {"to_router": "always", "to_peer": "greater-zid"}}

# Every Zenoh runtime of a user site's process handed over to ``app``, two worker threads (RON,
# read by Zenoh once, when the process first uses a runtime: see use_site_runtime).
RUNTIME_ENV = "ZENOH_RUNTIME"
SITE_RUNTIME = (
    "(tx: (handover: app), rx: (handover: app), net: (handover: app), acc: (handover: app), app: (worker_threads: 2))"
)

_LOG_INITIALISED = False


def init_log() -> None:
    """Zenoh's own log, to stdout, from RUST_LOG (default: errors only). Idempotent."""
    global _LOG_INITIALISED
    if not _LOG_INITIALISED:
        zenoh.init_log_from_env_or("error")
        _LOG_INITIALISED = True


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free right now on ``host`` (the kernel's choice)."""
    return free_ports(1, host)[0]


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct free ports (held open together while choosing, so they differ)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def loopback_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def _option_key(key: str) -> str:
    """Config ``options`` keys may be dotted (``transport.link.tx.lease``) or Zenoh's own slashes."""
    return key if "/" in key else key.replace(".", "/")


def session_config(
    zenoh_cfg: Mapping[str, Any] | None,
    listen: Iterable[str] | None = None,
    connect: Iterable[str] = (),
    role: str = "site",
    credentials_file: str | None = None,
) -> zenoh.Config:
    """The zenoh.Config of one process.

    ``zenoh_cfg``: the resolved config's ``zenoh`` section (mode = the topology, listen,
    connect, multicast_scouting, options). ``listen``: this process's endpoints (the
    section's ``listen`` is used only when this is None: the orchestrator's; a peer always
    gets its own), dropped where the session must not listen (a client). ``connect``:
    endpoints to connect to in addition to the section's own (the orchestrator's endpoint
    for a peer). ``role``: ``site`` (a user's peer process) or ``orchestrator``.
    ``credentials_file``: the run's credentials (network.auth; CredentialsError if
    unusable); None: no authentication.
    """
    zc = dict(zenoh_cfg or {})
    topology = zc.get("mode", "peer")
    endpoints = list(listen if listen is not None else (zc.get("listen") or []))
    if not listens(topology, role):
        endpoints = []
    peers = list(dict.fromkeys(list(connect) + list(zc.get("connect") or [])))
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(session_mode(topology, role)))
    conf.insert_json5("listen/endpoints", json.dumps(endpoints))
    conf.insert_json5("connect/endpoints", json.dumps(peers))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(zc.get("multicast_scouting", False))))
    conf.insert_json5("transport/link/tx/lease", json.dumps(LEASE_MS))
    # Of two peers that learn of each other by gossip, only the one with the greater id
    # dials (Zenoh's default: both do). Two simultaneous opens of one pair were refused by
    # each other now and then once usrpwd made the handshake longer, leaving the pair
    # without a link (2 of 14 runs of 3 peers measured here: "did not see every other peer").
    conf.insert_json5("scouting/gossip/autoconnect_strategy", json.dumps(GOSSIP_AUTOCONNECT))
    if credentials_file is not None:
        for key, value in secret_options(credentials_file, endpoints=[*endpoints, *peers]).items():
            conf.insert_json5(key, json.dumps(value))
    for key, value in (zc.get("options") or {}).items():
        conf.insert_json5(_option_key(key), json.dumps(value))
    return conf


def secret_options(path: str, *, endpoints: Iterable[str] = ()) -> dict[str, Any]:
    """The Zenoh config entries of a session holding secret file ``path``: the run's user/password
    pair (network.auth) or a process's TLS identity (network.identity), told apart by the content.
    ``endpoints``: the session's own listen and connect endpoints; an identity takes ``tls/``
    ones only (CredentialsError naming the first that is not)."""
    text = auth.read_secret(path)
    if not identity.is_identity_text(text):
        return auth.session_options(auth.parse(text, path), path)
    for ep in endpoints:
        if not ep.startswith("tls/"):
            raise auth.CredentialsError(f"{path}: a TLS identity takes tls/ endpoints, got {ep}")
    return identity.parse(text, path).session_options()


def use_site_runtime() -> None:
    """A user site's Zenoh runtime, :data:`SITE_RUNTIME`, unless ``$ZENOH_RUNTIME`` is set already.

    A process-wide setting: the peer process's entry calls it before it opens its session
    (Zenoh reads the variable once, at its first use of a runtime)."""
    os.environ.setdefault(RUNTIME_ENV, SITE_RUNTIME)


def open_session(
    zenoh_cfg: Mapping[str, Any] | None,
    listen: Iterable[str] | None = None,
    connect: Iterable[str] = (),
    role: str = "site",
    credentials_file: str | None = None,
) -> zenoh.Session:
    """A session from :func:`session_config` (``role="orchestrator"``: the router of the client topology)."""
    init_log()
    return zenoh.open(session_config(zenoh_cfg, listen, connect, role, credentials_file))


def state_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """The per-step SVO state publisher: express, REAL_TIME, reliable, BLOCK; remote
    destinations only (the peer's own ``svo/*`` subscriber never sees its own states)."""
    return session.declare_publisher(
        key,
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        allowed_destination=zenoh.Locality.REMOTE,
    )


def local_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher heard only by this session's own subscribers (a peer's wake-up poke)."""
    return session.declare_publisher(key, allowed_destination=zenoh.Locality.SESSION_LOCAL)


def control_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Status / control messages: reliable, BLOCK, but below the state traffic."""
    return session.declare_publisher(
        key,
        priority=zenoh.Priority.INTERACTIVE_HIGH,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def query_one(session: zenoh.Session, selector: str, timeout_s: float) -> bytes | None:
    """The payload of the first OK reply to ``selector``, or None (no queryable answered in time)."""
    for reply in session.get(selector, timeout=timeout_s):
        ok = reply.ok
        if ok is not None:
            return ok.payload.to_bytes()
    return None
