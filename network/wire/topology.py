"""How the Zenoh sessions of a run meet: the two topologies, and the mode each role opens its session in.

* ``peer`` (the default): every process is a Zenoh peer. Each user site connects to the
  orchestrator's endpoint; gossip scouting tells it the other sites' locators, so the sites
  mesh and the state messages go peer to peer (one TCP hop, no relay). Needs every site to
  reach every other site's listen address.
* ``client``: the orchestrator's session is a Zenoh *router*; every user site is a *client*
  of it (one outgoing TCP connection, no listening socket), and every message, the states
  included, is relayed by the router. Works through NAT and firewalls that let only the
  orchestrator's port in; costs one more hop per state.

The config's ``zenoh.mode`` names the topology (network.transport opens the sessions).
"""

from __future__ import annotations

TOPOLOGIES = ("peer", "client")
ROLES = ("site", "orchestrator")  # a user site's peer process, or the orchestrator


def session_mode(topology: str, role: str) -> str:
    """The Zenoh mode (``peer``, ``client`` or ``router``) a ``role`` opens its session in."""
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    if topology == "client":
        return "router" if role == "orchestrator" else "client"
    return "peer"


def listens(topology: str, role: str) -> bool:
    """Whether that session listens at all (a Zenoh client given listen endpoints would open them)."""
    return session_mode(topology, role) != "client"
