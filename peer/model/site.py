"""One user site's model over a run: its state, its parameters for each membership view, and the
scheme's update from what it took of its senders. Pure: no I/O, no clock.

The peer process wraps one :class:`SiteModel` with its inbox, recorder and publisher
(peer.process.loops.Site); the reference simulator steps N of them in one loop
(orchestrator.analysis.reference). Both therefore compute every state with the same calls in
the same order, and a lockstep run equals the reference to the last bit.

What a site takes at update k is, per sender of its view (ascending), the step m of the newest
state it holds (-1: the sender's known initial state, not heard from yet) and that state's copy
position and velocity; :meth:`SiteModel.advance` then applies the membership rules
(peer.model.membership): a late joiner not heard from yet is not held, a joiner starts from
the copies it holds, the copy mass and the coordination gain follow N_live and the count held.

A ``stateful`` scheme (``wave``) keeps a node beside the site state (:attr:`SiteModel.node`),
stepped by the scheme with the senders' indices (it tells a new message from one already used),
and its message comes from the node; the pairs a site takes are then the ones its senders
addressed to it (``per_receiver``: network.wire.codec version 3, :func:`inbox_terms`).
"""

from __future__ import annotations

from typing import Callable, Sequence

from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.couplers import dead_reckoned
from haptic_coop.peer.model.dynamics import SiteState, StepForces
from haptic_coop.peer.model.membership import JOIN, Membership, View, held
from haptic_coop.peer.model.params import SiteParams, initial_state, site_params, users_of
from haptic_coop.peer.model.profiles import drive

NAN = float("nan")

__all__ = ["SiteModel", "first_message", "inbox_terms", "senders_of"]


def inbox_terms(cfg: dict, index: int) -> tuple[dict[int, tuple[float, float]], int | None]:
    """What node ``index``'s inbox needs from the scheme: per sender, the pair it holds for it before
    hearing from it (the pair of the sender's step-0 message addressed to ``index``: a stateless
    scheme's initial copy state, a stateful scheme's first message), and the slot of the pair it
    takes from a message (None: a broadcast, version 2; its own index for a per-receiver scheme)."""
    scheme = schemes.get(cfg["scheme"])
    n = len(users_of(cfg))
    x0 = float(cfg["svo"].get("x0_m", 0.0))
    if not getattr(scheme, "stateful", False):
        return {s: (x0, 0.0) for s in range(n) if s != index}, None
    per = bool(getattr(scheme, "per_receiver", False))
    out = {}
    for s in range(n):
        if s != index:
            first = first_message(cfg, s)
            pair = first[2 * index : 2 * index + 2] if per else first
            out[s] = (float(pair[0]), float(pair[1]))
    return out, index if per else None


def senders_of(cfg: dict, index: int) -> list[int]:
    """The nodes whose messages node ``index`` takes, ascending: the scheme's ``lines`` into it (a
    user of a server hears the server alone), every other node by default. A node that is no
    sender of ``index`` sends it nothing: its link is silent (the receiver holds its first message)."""
    scheme = schemes.get(cfg["scheme"])
    n = len(users_of(cfg))
    if hasattr(scheme, "lines"):
        return sorted(s for s, r in scheme.lines(scheme.terms(cfg), n) if r == index)
    return [s for s in range(n) if s != index]


def first_message(cfg: dict, index: int) -> tuple[float, ...]:
    """A stateful scheme's message of node ``index`` at step 0 (its initial state and node), as every
    receiver holds it before hearing from it (a late joiner's too: it is not held until heard)."""
    scheme = schemes.get(cfg["scheme"])
    x0 = float(cfg["svo"].get("x0_m", 0.0))
    node = scheme.start(cfg, index, len(users_of(cfg)), x0)
    return tuple(scheme.message(SiteState(*initial_state(cfg, index)), node))


class SiteModel:
    """Site ``index`` of a resolved config under membership schedule ``mem``.

    ``state``: its (x_HD, ẋ_HD, x_O, ẋ_O) after the last update (NaN before it has one);
    ``params``: the parameters of the lean path (:meth:`update`), every sender held.
    """

    def __init__(
        self, cfg: dict, index: int, mem: Membership, device: Callable[[int], tuple[float, float]] | None = None
    ):
        self.cfg = cfg
        self.index = index
        self.scheme = schemes.get(cfg["scheme"])
        n = len(users_of(cfg))
        init = initial_state(cfg, index)
        self.x0_device, self.x0_copy = init[0], init[2]
        self.state = SiteState(*init) if mem.has_state(index, 0) else SiteState(NAN, NAN, NAN, NAN)
        self.drive = drive(users_of(cfg)[index], float(cfg["rate_hz"]))[0].value  # F_h [N] or x_t [m] at update k
        self.integrator = cfg.get("integrator", "forward_euler")
        self.reckon = cfg["network"].get("stale", "hold") == "extrapolate"  # dead reckoning of stale states
        self.timestep = 1.0 / float(cfg["rate_hz"])
        self.late = [mem.late(s) for s in range(n)]
        self._params: dict[tuple[int, int], SiteParams] = {}
        self.params = self.params_for(n, n - 1)
        self.stateful = bool(getattr(self.scheme, "stateful", False))
        self.per_receiver = bool(getattr(self.scheme, "per_receiver", False))
        self._senders = tuple(s for s in range(n) if s != index)  # the lean update's: the view's, every one held
        if self.stateful:
            self.node = self.scheme.start(cfg, index, n, self.x0_copy)
            self.terms = self.scheme.terms(cfg)  # the scheme's own parameters (wave: b, ε, α, λ)
            self._step = self.scheme.step
            self.update = self._node_update  # type: ignore[method-assign]
        else:
            self.node = None
            self._update = self.scheme.update
        if device is not None:
            self.update, self.advance = self._sensed(device)  # type: ignore[method-assign]

    def _sensed(self, device: Callable[[int], tuple[float, float]]) -> tuple[Callable, Callable]:
        """A device that is read, not simulated: ``device(k)`` is its (x_HD [m], ẋ_HD [m/s]) when
        update k begins (a driver's reading in the peer; the trace's row k in the reference). Update k
        takes it as the device part of the state it steps from, and it stays the device part of the
        state it makes (row k records what update k read); the copy integrates as always."""
        update, advance = self.update, self.advance

        def sensed_update(k: int, steps: Sequence[int], xs: Sequence[float], vs: Sequence[float]) -> StepForces:
            x, v = device(k)
            self.state = self.state._replace(x_device=x, v_device=v)
            forces = update(k, steps, xs, vs)
            self.state = self.state._replace(x_device=x, v_device=v)
            return forces

        def sensed_advance(k, view, steps, xs, vs):
            x, v = device(k)
            if self.state.x_copy == self.state.x_copy:  # it has a state (NaN before it joined)
                self.state = self.state._replace(x_device=x, v_device=v)
            out = advance(k, view, steps, xs, vs)
            self.state = self.state._replace(x_device=x, v_device=v)
            return out

        return sensed_update, sensed_advance

    def message(self) -> tuple:
        """What this site sends after its last update (the scheme's message: a pair, or a pair per receiver)."""
        if self.stateful:
            return self.scheme.message(self.state, self.node)
        return self.scheme.message(self.state)

    def _node_update(self, k: int, steps: Sequence[int], xs: Sequence[float], vs: Sequence[float]) -> StepForces:
        """The lean update of a stateful scheme: every sender of the view held."""
        self.state, self.node, forces = self._step(
            self.params, self.terms, self.state, self.node, self._senders, steps, xs, vs, self.drive(k), self.integrator
        )
        return forces

    def params_for(self, n_live: int, n_coupled: int) -> SiteParams:
        """The parameters with N_live sites (the copy mass m_O / N_live) and ``n_coupled`` held senders."""
        key = (n_live, n_coupled)
        if key not in self._params:
            self._params[key] = site_params(self.cfg, self.index, n_live, n_coupled)
        return self._params[key]

    def reckoned(self, k: int, steps: Sequence[int], xs: Sequence[float], vs: Sequence[float]) -> list[float]:
        """The senders' positions dead-reckoned to update k (network.stale: extrapolate): a state of step
        m is k − m updates old (m = -1, the initial state, counts as step 0)."""
        return [
            dead_reckoned(x, v, k - (m if m > 0 else 0), self.timestep) for x, v, m in zip(xs, vs, steps, strict=True)
        ]

    def update(self, k: int, steps: Sequence[int], xs: Sequence[float], vs: Sequence[float]) -> StepForces:
        """The lean update k: every sender of the view held, :attr:`params` as they are. Returns the forces."""
        if self.reckon:
            xs = self.reckoned(k, steps, xs, vs)
        self.state, forces = self._update(self.params, self.state, xs, vs, self.drive(k), self.integrator)
        return forces

    def advance(
        self, k: int, view: View, steps: Sequence[int], xs: Sequence[float], vs: Sequence[float]
    ) -> tuple[StepForces | None, bool]:
        """Update k as ``view`` says (a JOIN or an UPDATE, not IDLE), from what was taken of each of its
        senders. Returns (the forces, None for a join; whether every sender was held, so that the lean
        :meth:`update` may take over with the parameters this update used)."""
        coupled, senders = steps, view.senders
        if any(self.late[s] for s in view.senders):
            keep = [c for c, s in enumerate(view.senders) if held(self.late[s], steps[c])]
            xs, vs, coupled = [xs[c] for c in keep], [vs[c] for c in keep], [steps[c] for c in keep]
            senders = tuple(view.senders[c] for c in keep)
        if view.kind == JOIN:
            self.state = self.scheme.join(self.x0_device, self.x0_copy, xs, vs)
            if self.stateful:
                self.node = self.scheme.join_node(self.node, self.state, senders, coupled)
            return None, False
        p = self.params_for(view.n_live, len(xs))
        if self.stateful:
            self.state, self.node, forces = self._step(
                p, self.terms, self.state, self.node, senders, coupled, xs, vs, self.drive(k), self.integrator
            )
        else:
            if self.reckon:
                xs = self.reckoned(k, coupled, xs, vs)
            self.state, forces = self._update(p, self.state, xs, vs, self.drive(k), self.integrator)
        every = len(xs) > 0 and len(xs) == len(view.senders)
        if every:
            self.params = p
            self._senders = view.senders
        return forces, every
