"""Where every session of a run listens and what it connects to, from the config's ``hosts`` and ``zenoh``.

* Every derived endpoint is ``tcp/``, or ``tls/`` in ``security.mode: tls`` (:func:`link_protocol`).
* The orchestrator listens on ``zenoh.listen`` if given; otherwise on one
  ``tcp/<address>:<free port>`` per distinct local address through which this machine
  reaches the hosts (the kernel's route source toward each host's address: 127.0.0.1 for
  local peers, the bridge's address for network namespaces, the outgoing interface's for ssh
  hosts). Nothing listens on 0.0.0.0 unless the config says so.
* A peer listens on ``tcp/<its host's address>:<its port>`` (port 0: the kernel's choice on
  that host, which Zenoh's gossip then advertises); in the ``client`` topology it does not
  listen at all (network.wire.topology).
* A peer connects to the orchestrator's endpoints it can reach: those on the address its
  host is reached through (0.0.0.0 / [::] replaced by that address).
"""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass

from haptic_coop.network.transport import free_port
from haptic_coop.network.wire.topology import listens
from haptic_coop.orchestrator.config.hosts import DEFAULT_ADDRESS, is_loopback, is_unspecified


@dataclass(frozen=True)
class PeerEndpoints:
    listen: list[str]  # the peer's own listen endpoints ([] in the client topology)
    connect: list[str]  # the orchestrator's endpoints it connects to


@dataclass(frozen=True)
class Endpoints:
    orchestrator: list[str]  # the orchestrator's listen endpoints (the router's in the client topology)
    peers: list[PeerEndpoints]  # one per user, in user order


def endpoint(address: str, port: int, proto: str = "tcp") -> str:
    """``tcp/10.0.0.1:7447``; an IPv6 address in brackets (``tcp/[fd00::1]:7447``)."""
    try:
        if ipaddress.ip_address(address).version == 6:
            return f"{proto}/[{address}]:{port}"
    except ValueError:
        pass
    return f"{proto}/{address}:{port}"


def split_endpoint(ep: str) -> tuple[str, str, int | None]:
    """``tcp/10.0.0.1:7447#iface=eth0`` → ("tcp", "10.0.0.1", 7447); the port is None if absent."""
    proto, _, rest = ep.partition("/")
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    host, port = rest, None
    if rest.startswith("["):
        host, _, tail = rest[1:].partition("]")
        port = int(tail[1:]) if tail.startswith(":") and tail[1:].isdigit() else None
    elif ":" in rest:
        host, _, p = rest.rpartition(":")
        port = int(p) if p.isdigit() else None
    return proto, host, port


def route_source(address: str) -> str:
    """The local address this machine sends from to reach ``address`` (no packet is sent: a UDP
    socket's connect only asks the kernel for the route). ValueError if it cannot be resolved."""
    if is_loopback(address) or is_unspecified(address):
        return DEFAULT_ADDRESS
    try:
        infos = socket.getaddrinfo(address, 9, type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise ValueError(f"cannot resolve {address!r}: {exc.strerror}") from None
    family, _, _, _, sockaddr = infos[0]
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        try:
            s.connect(sockaddr)
        except OSError as exc:
            raise ValueError(f"no route to {address} ({sockaddr[0]}): {exc.strerror}") from None
        return s.getsockname()[0]


def link_protocol(cfg: dict) -> str:
    """The Zenoh link protocol of the run's derived endpoints: ``tls`` in ``security.mode: tls``
    (mutual TLS, network.identity), else ``tcp``."""
    return "tls" if (cfg.get("security") or {}).get("mode") == "tls" else "tcp"


def plan(cfg: dict) -> Endpoints:
    """The endpoints of every session of the run described by resolved config ``cfg``
    (ValueError naming the host if one cannot be reached)."""
    n = len(cfg["users"])
    zc = cfg.get("zenoh") or {}
    topology = zc.get("mode", "peer")
    hosts = cfg.get("hosts") or [{"launch": "local", "address": DEFAULT_ADDRESS, "port": 0}] * n
    sources = []
    for i, h in enumerate(hosts):
        try:
            sources.append(route_source(h["address"]))
        except ValueError as exc:
            raise ValueError(f"hosts[{i}].address: {exc}") from None
    given = zc.get("listen")
    proto = link_protocol(cfg)
    orchestrator = list(given) if given else [endpoint(a, free_port(a), proto) for a in dict.fromkeys(sources)]
    peers = []
    for h, src in zip(hosts, sources, strict=True):
        listen = [endpoint(h["address"], int(h.get("port") or 0), proto)] if listens(topology, "site") else []
        peers.append(PeerEndpoints(listen, reachable(orchestrator, src)))
    return Endpoints(orchestrator, peers)


def reachable(orchestrator: list[str], source: str) -> list[str]:
    """The orchestrator endpoints a host reached through local address ``source`` connects to:
    those on ``source`` (an unspecified address stands for it); else every one not on the
    loopback (or every one, for a local host)."""
    out, rest = [], []
    for ep in orchestrator:
        proto, host, port = split_endpoint(ep)
        if is_unspecified(host):
            out.append(endpoint(source, port or 0, proto))
        elif host == source or (is_loopback(host) and is_loopback(source)):
            out.append(ep)
        elif is_loopback(source) or not is_loopback(host):
            rest.append(ep)
    return list(dict.fromkeys(out or rest))
