"""The in-process reference simulator: all N sites stepped together, vectorised with numpy.

It calls exactly the step code a peer process calls (peer.model.dynamics.step,
peer.model.couplers), with arrays of shape (N,) in place of floats, so a distributed run can
be checked against it to the last bit. Which neighbour state each site uses at each update
comes from a ``used_step`` table: from the seeded shim (what the network should have done)
or from the peers' own records (a replay of what they did). Each user's force (or hand
target) comes from the same scalar profile a peer evaluates (peer.model.profiles), called
per update per user in Python floats; who takes part when from the same membership
schedule (peer.model.membership), with the same rules for joins, leaves and dropped peers.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from haptic_coop.network.shim.inbox import sent_from
from haptic_coop.network.shim.schedule import link_schedule, used_steps
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.couplers import dead_reckoned
from haptic_coop.peer.model.dynamics import SiteState
from haptic_coop.peer.model.membership import IDLE, Membership, membership
from haptic_coop.peer.model.params import device_indices, initial_state, server_indices, stacked_params, users_of
from haptic_coop.peer.model.params import n_steps as config_steps
from haptic_coop.peer.model.profiles import drive
from haptic_coop.peer.model.site import NAN, SiteModel, first_message, senders_of


@dataclass
class Trace:
    """A run's trajectories, rows = states 0 … n_steps, columns = users.

    x_device, v_device, x_copy, v_copy: (n_steps+1, N)  [m, m/s]; NaN where a user has no
        state (before it joined, after it left: see ``live``)
    f_coupling, f_coordination, f_human: (n_steps+1, N) [N], forces applied in the update that
        produced the row (F_VC, F_T, F_h; a site's first row, its initial state, holds zeros)
    used_step: (n_steps+1, N, N) int64, [k, i, j] = step of site j's state that site i
        used in the update producing state k; -1 if none had arrived yet (the known
        initial state was used), if i did not take j's state at k, and on the diagonal
    t_s: (n_steps+1,) time of each row [s]
    live: (n_steps+1, N) bool, user i has a state at row k (peer.model.membership); default all
    sent: a per-receiver scheme's messages (rows, N, N): [m, s, r] the first value of the pair
        site s addressed to r after update m (wave: u_sr [√W]); None for other schemes. Not one of
        :meth:`arrays` (it is not per-user columns): the energy ledger reads it.
    servers: (S,) int64, the columns that are a scheme's server nodes (centralized: the object,
        its device columns repeating it), not users: :attr:`viewers` leaves them out of Δ
    """

    t_s: np.ndarray
    x_device: np.ndarray
    v_device: np.ndarray
    x_copy: np.ndarray
    v_copy: np.ndarray
    f_coupling: np.ndarray
    f_coordination: np.ndarray
    f_human: np.ndarray
    used_step: np.ndarray
    live: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    sent: np.ndarray | None = field(default=None, repr=False, compare=False)
    servers: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64), compare=False)

    def __post_init__(self) -> None:
        if self.live.shape != self.x_copy.shape:
            self.live = np.ones(self.x_copy.shape, dtype=bool)
        self.servers = np.asarray(self.servers, dtype=np.int64).reshape(-1)

    @property
    def viewers(self) -> np.ndarray:
        """``live`` without the server columns (rows, N): the users whose copies (or views) Δ is over."""
        if not self.servers.size:
            return self.live
        out = self.live.copy()
        out[:, self.servers] = False
        return out

    @property
    def n_users(self) -> int:
        return self.x_copy.shape[1]

    @property
    def n_steps(self) -> int:
        return self.x_copy.shape[0] - 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "sent"}


def live_rows(mem: Membership, n_steps: int) -> np.ndarray:
    """(n_steps+1, N) bool: site i has a state at row k (J_i ≤ k ≤ L_i)."""
    k = np.arange(n_steps + 1)[:, None]
    return (np.array(mem.joins)[None, :] <= k) & (k <= np.array(mem.leaves)[None, :])


def taken(mem: Membership, n_steps: int) -> np.ndarray:
    """(n_steps+1, N, N) bool: [k, r, s] = site r takes site s's state at step k (it updates or joins)."""
    n = mem.n
    out = np.zeros((n_steps + 1, n, n), dtype=bool)
    for r in range(n):
        k = 1
        while k <= n_steps:
            view = mem.view(r, k)
            end = min(mem.next_change(r, k), n_steps + 1)
            if view.kind != IDLE and view.senders:
                out[k:end, r, list(view.senders)] = True
            k = end
    return out


def scheduled_used_steps(
    cfg: Mapping[str, Any], n_steps: int | None = None, mem: Membership | None = None
) -> np.ndarray:
    """The (n_steps+1, N, N) table of neighbour steps the seeded shim makes usable.

    The links are scheduled over the whole run, as the peers schedule them, even for a
    shorter table: with netem's slots a message's departure depends on the messages after
    it (they share slots), so a shorter schedule could end differently. With a membership
    schedule ``mem`` (default: the config's), a late joiner sends nothing before its join
    step, and an entry is -1 wherever the receiver does not take that sender's state (as a
    peer records it), and throughout where the sender is none of the receiver's (a scheme's
    ``lines``: peer.model.site.senders_of).
    """
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else n_steps
    horizon = max(config_steps(cfg), n_steps)
    mem = membership(cfg) if mem is None else mem
    table = np.full((n_steps + 1, n, n), -1, dtype=np.int64)
    for dst in range(n):
        for src in senders_of(cfg, dst):  # a node that sends dst nothing: its entries stay -1
            if src != dst:
                sched = link_schedule(cfg["network"], src, dst, horizon + 1, cfg["rate_hz"])
                table[:, dst, src] = used_steps(sent_from(sched, mem.joins[src]), n_steps)
    if not mem.trivial:
        table[~taken(mem, n_steps)] = -1
    return table


def usable_steps(cfg: Mapping[str, Any], mem: Membership | None = None):
    """``usable(s, r)``: per message of the run of link s→r, the first update that may use it
    (network.shim.schedule.NEVER where lost), as the seeded shim schedules it (a late joiner sends
    nothing before its join step)."""
    mem = membership(cfg) if mem is None else mem
    n_messages = config_steps(cfg) + 1

    def usable(src: int, dst: int) -> np.ndarray:
        sched = link_schedule(cfg["network"], src, dst, n_messages, cfg["rate_hz"])
        return sent_from(sched, mem.joins[src]).usable_step

    return usable


def recorded_devices(cfg: Mapping[str, Any], trace: Trace) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The read devices of a run (peer.model.params.device_indices) as :func:`simulate` takes them:
    row k of the trace's device columns is what update k read."""
    return {i: (trace.x_device[:, i], trace.v_device[:, i]) for i in device_indices(cfg)}


def simulate(
    cfg: Mapping[str, Any],
    used_step: np.ndarray | None = None,
    n_steps: int | None = None,
    *,
    backend: str = "auto",
    drops: Mapping[tuple[int, int], int] | None = None,
    members: Membership | None = None,
    devices: Mapping[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> Trace:
    """Run all N sites of a resolved config for ``n_steps`` updates (default duration_s · rate_hz).

    ``used_step``: (n_steps+1, N, N) table as in :class:`Trace`; default: the seeded shim's.
    Entries must satisfy -1 <= used_step[k, i, j] <= k-1 off the diagonal.
    ``drops``: unplanned leaves {(viewer, site): first update without it} (peers that died);
    ``members``: a whole membership schedule instead of the config's (the per-phase
    stability check).
    ``devices``: {user: (x_HD, ẋ_HD)}, arrays of shape (n_steps+1,), for users whose device is read,
    not simulated (a driver's: peer.device): element k is what update k read, the trace's row k
    (:func:`recorded_devices`); default: every device is the model's.
    ``backend``: "floats" steps each site's model (peer.model.site.SiteModel, the peer's own)
    with Python floats, as a peer does; "arrays" steps all sites at once on (N,) arrays, for a
    scheme whose update is elementwise (``vectorized``) and a run without membership changes
    (otherwise it is "floats"); "auto" picks the faster for N (floats up to
    FLOAT_BACKEND_MAX_USERS). The results are bit-identical: IEEE arithmetic is elementwise.
    """
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else int(n_steps)
    mem = members if members is not None else membership(cfg, drops)
    if used_step is None:
        used_step = scheduled_used_steps(cfg, n_steps, mem)
    used_step = np.asarray(used_step, dtype=np.int64)
    if used_step.shape != (n_steps + 1, n, n):
        raise ValueError(f"used_step must have shape {(n_steps + 1, n, n)}, got {used_step.shape}")
    scheme = schemes.get(cfg["scheme"])
    vectorized = mem.trivial and getattr(scheme, "vectorized", False)
    if devices:
        vectorized = False  # a read device is a per-site input: the sites' own models take it
    if backend == "auto":
        backend = "arrays" if vectorized and n > FLOAT_BACKEND_MAX_USERS else "floats"
    if backend not in ("floats", "arrays"):
        raise ValueError(f"backend must be 'auto', 'floats' or 'arrays', got {backend!r}")
    integrator = cfg.get("integrator", "forward_euler")
    run = Run(cfg, n, n_steps, used_step, integrator, mem, devices)
    columns = run.arrays() if backend == "arrays" and vectorized else run.sites()
    t = np.arange(n_steps + 1) / float(cfg["rate_hz"])
    return Trace(t, *columns, used_step.copy(), live_rows(mem, n_steps), sent=run.sent, servers=server_indices(cfg))


# Measured crossover (bench_model): per-site float calls win up to about N = 5.
FLOAT_BACKEND_MAX_USERS = 5


class Run:
    """One simulation's inputs, and the two ways of stepping it: every site's model in one loop
    (:meth:`sites`, any membership), or every site at once on arrays (:meth:`arrays`, a vectorized
    scheme and no membership changes)."""

    def __init__(
        self, cfg, n: int, n_steps: int, used_step: np.ndarray, integrator: str, mem: Membership, devices=None
    ):
        self.cfg, self.n, self.n_steps, self.integrator, self.mem = cfg, n, n_steps, integrator, mem
        self.devices = {i: (np.asarray(x).tolist(), np.asarray(v).tolist()) for i, (x, v) in (devices or {}).items()}
        self.scheme = schemes.get(cfg["scheme"])
        self.per_receiver = bool(getattr(self.scheme, "per_receiver", False))
        self.stateful = bool(getattr(self.scheme, "stateful", False))
        self.sent: np.ndarray | None = None  # per receiver: the messages' first values, (rows, N, N)
        self.used = used_step
        # Column c of `others` is the c-th other site of each row, in ascending sender order,
        # the order a peer adds its neighbours in.
        self.others = np.array([[j for j in range(n) if j != i] for i in range(n)])
        # The known initial copy state stands in for a neighbour not heard from yet (-1); it is row 0.
        self.gather = np.maximum(used_step[:, np.arange(n)[:, None], self.others], 0)  # (rows, N, N-1)

    def drive_rows(self):
        """Per update k, the N drives as an array (the peers' own scalar functions, per user): one
        fixed array if every drive is constant."""
        rate = float(self.cfg["rate_hz"])
        drives = [drive(u, rate)[0] for u in users_of(self.cfg)]
        values = [p.value for p in drives]
        if all(p.settles_at == 1 for p in drives):
            fixed = np.array([v(1) for v in values])
            return lambda k: fixed
        return lambda k: np.array([v(k) for v in values])

    def sites(self):
        """Long because it is the peer's loop over its updates, N times over, in Python floats: each
        site's model (peer.model.site.SiteModel) takes, per sender of its membership view, the step
        and the pair the table names, and steps as a peer does (the lean update while its view holds
        and every sender is held, else :meth:`SiteModel.advance`: joins, late joiners, parameters for
        N_live). The pair is the sender's message of that step: its copy state, or (``per_receiver``)
        the pair it addressed to this site. A row where every site uses one step m of every
        neighbour takes them as a slice of row m (almost every row of a constant delay)."""
        n, mem, rows = self.n, self.mem, self.n_steps + 1
        models = [SiteModel(self.cfg, i, mem, self.reader(i)) for i in range(n)]
        nan7 = (NAN,) * 7
        out = [v for i, m in enumerate(models) for v in ((*m.state, 0.0, 0.0, 0.0) if mem.has_state(i, 0) else nan7)]
        per = self.per_receiver
        # xo_rows[m][s] (broadcast): site s's pair after update m; per receiver, xo_rows[m][r][s]: the
        # pair s addressed to r. Row 0 is what a receiver holds for a sender not heard from (step -1).
        own = self.stateful  # the message is the scheme's (a pair, or per receiver), not the copy state
        if per:
            first = [first_message(self.cfg, s) for s in range(n)]
            xo_rows = [[[first[s][2 * r] for s in range(n)] for r in range(n)]]
            vo_rows = [[[first[s][2 * r + 1] for s in range(n)] for r in range(n)]]
        elif own:
            first = [first_message(self.cfg, s) for s in range(n)]
            xo_rows = [[f[0] for f in first]]
            vo_rows = [[f[1] for f in first]]
        else:
            xo_rows = [[m.state.x_copy for m in models]]
            vo_rows = [[m.state.v_copy for m in models]]
        others = [tuple(j for j in range(n) if j != i) for i in range(n)]
        views = [mem.view(i, 1) for i in range(n)]
        change = [mem.next_change(i, 1) for i in range(n)]
        lean = [False] * n  # the site's view holds and every sender is held: its lean update
        same = self.same_step().tolist()
        extend = out.extend
        for k in range(1, rows):
            m = same[k]
            used = None
            new_x, new_v = [], []
            for i, model in enumerate(models):
                if k >= change[i]:
                    views[i], change[i], lean[i] = mem.view(i, k), mem.next_change(i, k), False
                view = views[i]
                if view.kind == IDLE:
                    extend(nan7)
                    new_x.append(NAN)
                    new_v.append(NAN)
                    continue
                senders = view.senders
                if m >= 0 and lean[i] and senders == others[i]:
                    rx, rv = (xo_rows[m][i], vo_rows[m][i]) if per else (xo_rows[m], vo_rows[m])
                    forces = model.update(k, [m] * (n - 1), rx[:i] + rx[i + 1 :], rv[:i] + rv[i + 1 :])
                else:
                    if used is None:
                        used = self.used[k].tolist()
                    u = used[i]
                    steps = [u[s] for s in senders]
                    if per:
                        xs = [xo_rows[st if st > 0 else 0][i][s] for st, s in zip(steps, senders, strict=True)]
                        vs = [vo_rows[st if st > 0 else 0][i][s] for st, s in zip(steps, senders, strict=True)]
                    else:
                        xs = [xo_rows[st if st > 0 else 0][s] for st, s in zip(steps, senders, strict=True)]
                        vs = [vo_rows[st if st > 0 else 0][s] for st, s in zip(steps, senders, strict=True)]
                    if lean[i]:
                        forces = model.update(k, steps, xs, vs)
                    else:
                        forces, lean[i] = model.advance(k, view, steps, xs, vs)
                s = model.state
                extend(s)
                extend(forces if forces is not None else (0.0, 0.0, 0.0))  # a join's row: its initial state
                if per:
                    new_x.append(model.message())
                elif own:
                    x, v = model.message()
                    new_x.append(x)
                    new_v.append(v)
                else:
                    new_x.append(s.x_copy)
                    new_v.append(s.v_copy)
            if per:
                sent = [msg if msg is not NAN else (NAN,) * (2 * n) for msg in new_x]
                xo_rows.append([[sent[s][2 * r] for s in range(n)] for r in range(n)])
                vo_rows.append([[sent[s][2 * r + 1] for s in range(n)] for r in range(n)])
            else:
                xo_rows.append(new_x)
                vo_rows.append(new_v)
        table = np.array(out).reshape(rows, n, 7)
        if per:  # [m, s, r]: the first value of the pair s addressed to r after update m (a wave)
            self.sent = np.array(xo_rows).transpose(0, 2, 1)
        return tuple(np.ascontiguousarray(table[:, :, c]) for c in range(7))

    def reader(self, i: int):
        """Site i's read device, as its model takes it (k -> (x_HD, ẋ_HD)), or None (the model's device)."""
        if i not in self.devices:
            return None
        xs, vs = self.devices[i]
        return lambda k: (xs[k], vs[k])

    def same_step(self) -> np.ndarray:
        """Per row, the one step m every site uses of every neighbour, or -1 (the general gather).

        Almost every update of a constant delay is such a row: the neighbour values are then
        a slice of one stored row."""
        first = self.gather[:, :1, :1]
        return np.where((self.gather == first).all(axis=(1, 2)), self.gather[:, 0, 0], -1)

    def arrays(self):
        """All sites at once on (N,) arrays; the neighbour mean adds rows of an (N-1, N) gather in sender order."""
        n = self.n
        p = stacked_params(self.cfg)
        rows = self.n_steps + 1
        xd, vd, xo, vo, fvc, ft, fh = (np.zeros((rows, n)) for _ in range(7))
        xd[0], vd[0], xo[0], vo[0] = np.array([initial_state(self.cfg, i) for i in range(n)]).T
        # network.stale: extrapolate dead-reckons every neighbour position by (k − m)·T·v, as the peer does
        reckon, timestep = self.cfg["network"].get("stale", "hold") == "extrapolate", 1.0 / float(self.cfg["rate_hz"])
        others_t = np.ascontiguousarray(self.others.T)  # (N-1, N): [c, i] = c-th other of site i
        gather_t = np.ascontiguousarray(self.gather.transpose(0, 2, 1))  # (rows, N-1, N)
        same_step = self.same_step()
        drives = self.drive_rows()
        state = SiteState(xd[0].copy(), vd[0].copy(), xo[0].copy(), vo[0].copy())
        for k in range(1, rows):
            m = same_step[k]
            if m >= 0:
                nb_x, nb_v = xo[m][others_t], vo[m][others_t]
                if reckon:
                    nb_x = dead_reckoned(nb_x, nb_v, k - m, timestep)
            else:
                idx = gather_t[k]
                nb_x, nb_v = xo[idx, others_t], vo[idx, others_t]
                if reckon:
                    nb_x = dead_reckoned(nb_x, nb_v, k - idx, timestep)
            state, forces = self.scheme.update(p, state, nb_x, nb_v, drives(k), self.integrator)
            xd[k], vd[k], xo[k], vo[k] = state
            fvc[k], ft[k], fh[k] = forces
        return xd, vd, xo, vo, fvc, ft, fh
