"""Who may do what in a run: Zenoh's access control, on the common names of the run's certificates.

With ``security.mode: tls`` (network.identity) every session of the run enforces the same
policy on what arrives (``ingress``) over each of its links, the link's subject being the
certificate's common name of the process at its other end. Default: deny. Allowed:

* every process of the run and the observer: subscribe to anything of the run, subscribe to
  its liveliness tokens and query them (``history``), query its config;
* node i (``peer-<i>`` or ``server-<i>``): put ``svo/<i>``, ``status/<i>`` and ``rows/<i>``;
  declare and answer ``trace/<i>``; declare the token ``alive/<i>``; ask ``join/<i>``;
* the orchestrator: anything of the run. It holds the authority's key and could issue itself
  any certificate, so a narrower rule would protect nothing; and in the ``client`` topology
  it is the router that relays every node's messages, which reach the nodes over its link.

Everything a session sends (``egress``) is allowed: a session enforces what it receives, so a
forger's own session (whatever it is configured to do) cannot get past its neighbours'. A
holder of node 1's certificate who puts ``svo/2`` is dropped by every receiver; what it can
still do is speak as node 1, which the verdict catches (orchestrator.report.verdict).

:func:`policy` builds the policy (the JSON of Zenoh's ``access_control`` section) for a run's
nodes; the orchestrator hands it to every process inside its identity.
"""

from __future__ import annotations

from typing import Any, Sequence

from haptic_coop.network.identity import OBSERVER, ORCHESTRATOR
from haptic_coop.network.wire import keys

# Zenoh's names of what a message does (zenoh_config::AclMessage), every one of them
ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


def _rule(rule_id: str, messages: Sequence[str], key_exprs: Sequence[str], flow: str = "ingress") -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(key_exprs),
    }


def policy(run_id: str, nodes: Sequence[str]) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for run ``run_id`` whose node i has common name ``nodes[i]``
    (network.identity.node_name)."""
    everything = f"{keys.PREFIX}/{run_id}/**"
    everyone = [ORCHESTRATOR, OBSERVER, *nodes]
    rules = [
        _rule("send", ALL_MESSAGES, [everything], flow="egress"),
        _rule("listen", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"], [everything]),
        _rule("config", ["query"], [keys.config(run_id)]),
        _rule("orchestrator", ALL_MESSAGES, [everything]),
    ]
    subjects = [{"id": f"s-{name}", "cert_common_names": [name]} for name in everyone]
    policies = [
        {"id": "everyone", "rules": ["send", "listen", "config"], "subjects": [f"s-{n}" for n in everyone]},
        {"id": "p-orchestrator", "rules": ["orchestrator"], "subjects": [f"s-{ORCHESTRATOR}"]},
    ]
    for i, name in enumerate(nodes):
        own = [
            _rule(f"{name}-put", ["put"], [keys.svo_state(run_id, i), keys.status(run_id, i), keys.rows(run_id, i)]),
            _rule(f"{name}-trace", ["declare_queryable", "reply"], [keys.trace(run_id, i)]),
            _rule(f"{name}-alive", ["liveliness_token"], [keys.alive(run_id, i)]),
            _rule(f"{name}-join", ["query"], [keys.join(run_id, i)]),
        ]
        rules += own
        policies.append({"id": f"p-{name}", "rules": [r["id"] for r in own], "subjects": [f"s-{name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
