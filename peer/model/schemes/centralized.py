"""``centralized``: one authoritative SVO on a server node (the client-server architecture of
Buttolo, Oboe & Hannaford 1997; compared with distributed ones by Fotoohi, Sirouspour & Capson,
IJRR 2007). The server is a node of its own, after the users (config ``users``: derived, ``role:
server``), a process like any peer; no user keeps a copy.

Per update (T = 1/rate_hz, forward Euler as everywhere; d_up, d_down the link delays in steps):

    server:  F_O = Σ_i K_VCi (x_HDi(k−d_up) − x_O) + B_VCi (ẋ_HDi(k−d_up) − ẋ_O)
             m_O ẍ_O = F_O − b_O ẋ_O                      (m_O whole, b_O: the svo section)
    user i:  (x_Oi, ẋ_Oi) = (x_O, ẋ_O)(k−d_down)           its view: the newest server state it holds
             F_VC = K_VC (x_HD − x_Oi) + B_VC (ẋ_HD − ẋ_Oi)
             m_HD ẍ_HD = F_h − F_VC − b_HD ẋ_HD

A user's message is its device state (x_HD, ẋ_HD), the server's is the object's (x_O, ẋ_O): one
pair each, to all (wire version 2); only the server uses the users' and only the users the
server's (:meth:`Centralized.lines`: the star; a user's transport subscribes to the server
alone). The object is coherent by construction: every view is a past server state, so with equal
delays every user sees the same one and Δ over the users is exactly 0; the price is the round
trip d_up + d_down inside every user's haptic loop (the exact analysis: its maximum stable K_VC).

In the trace a user's copy columns hold its view, and the server's device columns repeat its
object's (it has no device): every row of a node is still (x_HD, ẋ_HD, x_O, ẋ_O), and its message
is always its first two. The coordination section's K_T, B_T are not used (gain 0); each user's
coupling (K_VC, B_VC, overrides included) is its coupler on both ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Mapping, NamedTuple, Sequence

from haptic_coop.peer.model.dynamics import INTEGRATORS, SiteState, StepForces, human_force
from haptic_coop.peer.model.params import SiteParams, server_indices, site_params, users_of


class CentralTerms(NamedTuple):
    """The scheme's parameters: the server's index, the object's m_O [kg] and b_O [N·s/m], and per
    node its coupler (K_VC [N/m], B_VC [N·s/m]) as the server applies it (the server's own unused)."""

    server: int
    svo_mass: float
    svo_damping: float
    couplers: tuple[tuple[float, float], ...]


class CentralNode(NamedTuple):
    """What a node knows of itself beyond its state: whether it is the server."""

    server: bool


def _euler(x, v, a, timestep: float, integrator: str):
    """(x, ẋ) one step on from acceleration ``a``, as peer.model.dynamics.step integrates a body."""
    v_new = v + timestep * a
    if integrator == "forward_euler":
        return x + timestep * v, v_new
    if integrator == "semi_implicit_euler":
        return x + timestep * v_new, v_new
    raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")


def server_update(p: SiteParams, terms: CentralTerms, state: SiteState, couplers, xs, vs, integrator: str):
    """The object's update from the users' device states it holds (``couplers``: their (K_VC, B_VC)),
    summed in sender order. Returns (state, forces); floats, or arrays of probes (the linear model)."""
    x_o, v_o = state.x_copy, state.v_copy
    total = 0.0 * x_o
    for (k, b), x, v in zip(couplers, xs, vs, strict=True):
        total = total + (k * (x - x_o) + b * (v - v_o))
    x_new, v_new = _euler(x_o, v_o, (total - terms.svo_damping * v_o) / terms.svo_mass, p.timestep, integrator)
    return SiteState(x_new, v_new, x_new, v_new), StepForces(total, 0.0 * total, 0.0 * total)


def user_update(p: SiteParams, state: SiteState, x_view, v_view, drive, integrator: str):
    """A user's device update, coupled to its view (x_view, v_view) of the object. Returns (state, forces)."""
    f_vc = p.coupling_stiffness * (state.x_device - x_view) + p.coupling_damping * (state.v_device - v_view)
    f_h = drive if p.hand is False else human_force(p, state, drive)
    a = (f_h - f_vc - p.device_damping * state.v_device) / p.device_mass
    x_new, v_new = _euler(state.x_device, state.v_device, a, p.timestep, integrator)
    return SiteState(x_new, v_new, x_view, v_view), StepForces(f_vc, 0.0 * f_vc, f_h)


@dataclass(frozen=True)
class Centralized:
    """The ``centralized`` scheme (module docstring)."""

    name: str = "centralized"
    symbol: str = "C_N"
    description: str = "one authoritative SVO on a server node, every device coupled to it over the network"
    vectorized: ClassVar[bool] = False
    stateful: ClassVar[bool] = True  # a node knows its role; a user's message is its device, not a copy
    per_receiver: ClassVar[bool] = False  # one pair to all
    servers: ClassVar[int] = 1  # nodes after the users (config users: derived, role server)
    message_fields: ClassVar[tuple[str, ...]] = ("x", "v")  # x_HD, ẋ_HD of a user; x_O, ẋ_O of the server
    node_fields: ClassVar[tuple[str, ...]] = ()
    stale_policies: ClassVar[tuple[str, ...]] = ("hold",)
    stiffness_key: ClassVar[str] = "coupling.stiffness"  # K_VC holds the users to the object (K_T unused)

    def coordination_gain(self, n_coupled: int) -> float:
        """0: no copy is coupled to another (K_T, B_T unused)."""
        return 0.0

    def terms(self, cfg: Mapping[str, Any]) -> CentralTerms:
        """The server's index, the object's mass and damping, every node's coupler (its overrides)."""
        nodes = users_of(cfg)
        (server,) = server_indices(cfg)
        couplers = []
        for i in range(len(nodes)):
            p = site_params(cfg, i, len(nodes), 0)
            couplers.append((p.coupling_stiffness, p.coupling_damping))
        svo = cfg["svo"]
        return CentralTerms(server, float(svo["mass_kg"]), float(svo["damping"]), tuple(couplers))

    def phase_terms(self, terms: CentralTerms, live: Sequence[int]) -> CentralTerms:
        """The terms with the ``live`` nodes renumbered 0 … len(live)−1 (the exact analysis of a phase)."""
        live = list(live)
        return terms._replace(server=live.index(terms.server), couplers=tuple(terms.couplers[i] for i in live))

    def lines(self, terms: CentralTerms, n_nodes: int) -> list[tuple[int, int]]:
        """Who sends to whom (sender, receiver): every user to the server and back, ascending."""
        s = terms.server
        return sorted([(u, s) for u in range(n_nodes) if u != s] + [(s, u) for u in range(n_nodes) if u != s])

    # ------------------------------------------------------------ a node's life

    def start(self, cfg: Mapping[str, Any], index: int, n_users: int, x_copy: float) -> CentralNode:
        return CentralNode(index in server_indices(cfg))

    def step(
        self,
        p: SiteParams,
        terms: CentralTerms,
        state: SiteState,
        node: CentralNode,
        senders: Sequence[int],
        steps: Sequence[int],
        xs: Sequence[float],
        vs: Sequence[float],
        drive,
        integrator: str,
    ) -> tuple[SiteState, CentralNode, StepForces]:
        """One update from what was taken of ``senders`` (ascending; the server is the last node)."""
        if node.server:
            couplers = [terms.couplers[s] for s in senders]
            new, forces = server_update(p, terms, state, couplers, xs, vs, integrator)
            return new, node, forces
        if senders and senders[-1] == terms.server:
            x_view, v_view = xs[-1], vs[-1]
        else:  # the server gone (the run ends): the last view holds
            x_view, v_view = state.x_copy, state.v_copy
        new, forces = user_update(p, state, x_view, v_view, drive, integrator)
        return new, node, forces

    def join(self, x0_device: float, x0_copy: float, xs: Sequence[float], vs: Sequence[float]) -> SiteState:
        """A joiner's first state: its device at rest at ``x0_device``, its view the server state it
        holds (the last sender's: the server is the last node; svo.x0_m at rest if none)."""
        if xs:
            return SiteState(x0_device, 0.0, xs[-1], vs[-1])
        return SiteState(x0_device, 0.0, x0_copy, 0.0)

    def join_node(self, node: CentralNode, state: SiteState, senders: Sequence[int], steps: Sequence[int]):
        return node

    def message(self, state: SiteState, node: CentralNode) -> tuple[float, float]:
        """(x_HD, ẋ_HD): a user's device, the server's object (its device columns repeat it)."""
        return (state.x_device, state.v_device)

    # ------------------------------------------------------------ the linear model (probing)

    def linear_node(self, n_users: int) -> int:
        return 0

    def linear_fields(self, terms: CentralTerms) -> int:
        return 2

    def linear_step(self, p: SiteParams, terms: CentralTerms, state: SiteState, node, received, integrator):
        """:meth:`step` on probes, ``terms`` a phase's (:meth:`phase_terms`), ``received`` one
        (sender, x, v) per line into this node: the server's, or the users' (the server's own)."""
        senders = [s for s, _, _ in received]
        if terms.server not in senders:  # the server
            couplers = [terms.couplers[s] for s in senders]
            new, _ = server_update(
                p, terms, state, couplers, [x for _, x, _ in received], [v for _, _, v in received], integrator
            )
        else:
            _, x_view, v_view = received[senders.index(terms.server)]
            new, _ = user_update(p, state, x_view, v_view, 0.0 * state.x_device, integrator)
        pair = (new.x_device, new.v_device)
        return new, (), [pair for _ in received]

    def free_modes(self, terms: CentralTerms, n_users: int, anchored: int) -> int:
        """The whole group's translation (devices and object together), unless a hand holds a device."""
        return 1 if anchored == 0 else 0


SCHEME = Centralized()
