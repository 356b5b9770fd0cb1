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

from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from haptic_coop.network.shim.inbox import sent_from
from haptic_coop.network.shim.schedule import link_schedule, used_steps
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.couplers import dead_reckoned, neighbour_mean
from haptic_coop.peer.model.dynamics import SiteState, step
from haptic_coop.peer.model.membership import IDLE, JOIN, UPDATE, Membership, held, join_state, membership
from haptic_coop.peer.model.params import initial_state, site_params, stacked_params, users_of
from haptic_coop.peer.model.params import n_steps as config_steps
from haptic_coop.peer.model.profiles import drive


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

    def __post_init__(self) -> None:
        if self.live.shape != self.x_copy.shape:
            self.live = np.ones(self.x_copy.shape, dtype=bool)

    @property
    def n_users(self) -> int:
        return self.x_copy.shape[1]

    @property
    def n_steps(self) -> int:
        return self.x_copy.shape[0] - 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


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
    peer records it).
    """
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else n_steps
    horizon = max(config_steps(cfg), n_steps)
    mem = membership(cfg) if mem is None else mem
    table = np.full((n_steps + 1, n, n), -1, dtype=np.int64)
    for dst in range(n):
        for src in range(n):
            if src != dst:
                sched = link_schedule(cfg["network"], src, dst, horizon + 1, cfg["rate_hz"])
                table[:, dst, src] = used_steps(sent_from(sched, mem.joins[src]), n_steps)
    if not mem.trivial:
        table[~taken(mem, n_steps)] = -1
    return table


def simulate(
    cfg: Mapping[str, Any],
    used_step: np.ndarray | None = None,
    n_steps: int | None = None,
    *,
    backend: str = "auto",
    drops: Mapping[tuple[int, int], int] | None = None,
    members: Membership | None = None,
) -> Trace:
    """Run all N sites of a resolved config for ``n_steps`` updates (default duration_s · rate_hz).

    ``used_step``: (n_steps+1, N, N) table as in :class:`Trace`; default: the seeded shim's.
    Entries must satisfy -1 <= used_step[k, i, j] <= k-1 off the diagonal.
    ``drops``: unplanned leaves {(viewer, site): first update without it} (peers that died);
    ``members``: a whole membership schedule instead of the config's (the per-phase
    stability check).
    ``backend``: "floats" steps each site with Python floats, exactly as a peer does;
    "arrays" steps all sites at once on (N,) arrays; "auto" picks the faster for N (floats
    up to FLOAT_BACKEND_MAX_USERS). The results are bit-identical: IEEE arithmetic is elementwise.
    """
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else int(n_steps)
    mem = members if members is not None else membership(cfg, drops)
    if used_step is None:
        used_step = scheduled_used_steps(cfg, n_steps, mem)
    used_step = np.asarray(used_step, dtype=np.int64)
    if used_step.shape != (n_steps + 1, n, n):
        raise ValueError(f"used_step must have shape {(n_steps + 1, n, n)}, got {used_step.shape}")
    if backend == "auto":
        backend = "floats" if n <= FLOAT_BACKEND_MAX_USERS else "arrays"
    if backend not in ("floats", "arrays"):
        raise ValueError(f"backend must be 'auto', 'floats' or 'arrays', got {backend!r}")
    integrator = cfg.get("integrator", "forward_euler")
    run = Run(cfg, n, n_steps, used_step, integrator, mem)
    if mem.trivial:
        columns = run.floats() if backend == "floats" else run.arrays()
    else:
        columns = run.floats_members() if backend == "floats" else run.arrays_members()
    t = np.arange(n_steps + 1) / float(cfg["rate_hz"])
    return Trace(t, *columns, used_step.copy(), live_rows(mem, n_steps))


# Measured crossover (bench_model): per-site float calls win up to about N = 5.
FLOAT_BACKEND_MAX_USERS = 5


class Run:
    """One simulation's inputs, and the four ways of stepping it (floats or arrays; all present or not)."""

    def __init__(self, cfg, n: int, n_steps: int, used_step: np.ndarray, integrator: str, mem: Membership):
        self.cfg, self.n, self.n_steps, self.integrator, self.mem = cfg, n, n_steps, integrator, mem
        self.used = used_step
        rate = float(cfg["rate_hz"])
        self.drives = [drive(u, rate)[0] for u in users_of(cfg)]
        self.values = [p.value for p in self.drives]  # the peer's own scalar functions
        self.init = [initial_state(cfg, i) for i in range(n)]
        # network.stale: extrapolate dead-reckons every neighbour position by (k − m)·T·v, as the peer does
        self.reckon = cfg["network"].get("stale", "hold") == "extrapolate"
        self.timestep = 1.0 / rate
        # Column c of `others` is the c-th other site of each row, in ascending sender order,
        # the order a peer adds its neighbours in.
        self.others = np.array([[j for j in range(n) if j != i] for i in range(n)])
        # The known initial copy state stands in for a neighbour not heard from yet (-1); it is row 0.
        self.gather = np.maximum(used_step[:, np.arange(n)[:, None], self.others], 0)  # (rows, N, N-1)

    def drive_rows(self):
        """Per update k, the N drives as an array: one fixed array if every drive is constant."""
        if all(p.settles_at == 1 for p in self.drives):
            fixed = np.array([v(1) for v in self.values])
            return lambda k: fixed
        values = self.values
        return lambda k: np.array([v(k) for v in values])

    def floats(self):
        """Every site stepped on its own with Python floats, the peer's exact call sequence."""
        n, integrator, values = self.n, self.integrator, self.values
        reckon, dt = self.reckon, self.timestep
        params = [site_params(self.cfg, i) for i in range(n)]
        state = [SiteState(*s) for s in self.init]
        # One flat list of floats, 7 per site per step (x_HD, v_HD, x_O, v_O, F_VC, F_T, F_h):
        # numpy converts a flat float list far faster than nested tuples.
        out = [v for s in state for v in (*s, 0.0, 0.0, 0.0)]
        xo_rows = [[s.x_copy for s in state]]
        vo_rows = [[s.v_copy for s in state]]
        same = self.same_step().tolist()
        others_list = self.others.tolist()
        sites = list(zip(range(n), params, values, strict=True))
        extend = out.extend
        for k in range(1, self.n_steps + 1):
            m = same[k]
            new_states = []
            if m >= 0:
                rx, rv = xo_rows[m], vo_rows[m]
                for i, p, value in sites:
                    xs, vs = rx[:i] + rx[i + 1 :], rv[:i] + rv[i + 1 :]
                    if reckon:
                        xs = [dead_reckoned(x, v, k - m, dt) for x, v in zip(xs, vs, strict=True)]
                    s, f = step(p, state[i], neighbour_mean(xs), neighbour_mean(vs), value(k), integrator)
                    new_states.append(s)
                    extend(s)
                    extend(f)
            else:
                g = self.gather[k].tolist()
                for i, p, value in sites:
                    pairs = list(zip(g[i], others_list[i], strict=True))
                    xs, vs = [xo_rows[u][j] for u, j in pairs], [vo_rows[u][j] for u, j in pairs]
                    if reckon:
                        xs = [dead_reckoned(x, v, k - u, dt) for x, v, (u, _) in zip(xs, vs, pairs, strict=True)]
                    s, f = step(p, state[i], neighbour_mean(xs), neighbour_mean(vs), value(k), integrator)
                    new_states.append(s)
                    extend(s)
                    extend(f)
            state = new_states
            xo_rows.append([s[2] for s in new_states])
            vo_rows.append([s[3] for s in new_states])
        table = np.array(out).reshape(self.n_steps + 1, n, 7)
        return tuple(np.ascontiguousarray(table[:, :, c]) for c in range(7))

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
        xd[0], vd[0], xo[0], vo[0] = np.array(self.init).T
        others_t = np.ascontiguousarray(self.others.T)  # (N-1, N): [c, i] = c-th other of site i
        gather_t = np.ascontiguousarray(self.gather.transpose(0, 2, 1))  # (rows, N-1, N)
        same_step = self.same_step()
        drives = self.drive_rows()
        state = SiteState(xd[0].copy(), vd[0].copy(), xo[0].copy(), vo[0].copy())
        for k in range(1, rows):
            m = same_step[k]
            if m >= 0:
                nb_x, nb_v = xo[m][others_t], vo[m][others_t]
                if self.reckon:
                    nb_x = dead_reckoned(nb_x, nb_v, k - m, self.timestep)
            else:
                idx = gather_t[k]
                nb_x, nb_v = xo[idx, others_t], vo[idx, others_t]
                if self.reckon:
                    nb_x = dead_reckoned(nb_x, nb_v, k - idx, self.timestep)
            state, forces = step(p, state, neighbour_mean(nb_x), neighbour_mean(nb_v), drives(k), self.integrator)
            xd[k], vd[k], xo[k], vo[k] = state
            fvc[k], ft[k], fh[k] = forces
        return xd, vd, xo, vo, fvc, ft, fh

    # ------------------------------------------------------------ with joins, leaves, drops

    def floats_members(self):
        """Long because it is the peer's whole per-site logic in one loop (peer.process.loops.Site):
        per site and step its view (join, update, idle), the held states of the senders it takes,
        the parameters for its N_live and coupled count, then the same step call."""
        n, mem, integrator, values = self.n, self.mem, self.integrator, self.values
        rows = self.n_steps + 1
        out = np.full((rows, n, 7), np.nan)
        late = [mem.late(i) for i in range(n)]
        x0_copy = float(self.cfg["svo"].get("x0_m", 0.0))
        cache: dict[tuple[int, int, int], Any] = {}
        state: list[SiteState | None] = [SiteState(*self.init[i]) if mem.has_state(i, 0) else None for i in range(n)]
        xo_rows = [[s.x_copy if s else np.nan for s in state]]
        vo_rows = [[s.v_copy if s else np.nan for s in state]]
        for i, s in enumerate(state):
            if s is not None:
                out[0, i] = (*s, 0.0, 0.0, 0.0)
        views = [mem.view(i, 1) for i in range(n)]
        change = [mem.next_change(i, 1) for i in range(n)]
        for k in range(1, rows):
            used = self.used[k].tolist()
            new: list[SiteState | None] = []
            for i in range(n):
                if k >= change[i]:
                    views[i], change[i] = mem.view(i, k), mem.next_change(i, k)
                view = views[i]
                if view.kind == IDLE:
                    new.append(None)
                    continue
                u = used[i]
                pairs = [(u[s], s) for s in view.senders if held(late[s], u[s])]
                xs = [xo_rows[max(m, 0)][s] for m, s in pairs]
                vs = [vo_rows[max(m, 0)][s] for m, s in pairs]
                if self.reckon and view.kind != JOIN:
                    xs = [
                        dead_reckoned(x, v, k - max(m, 0), self.timestep)
                        for x, v, (m, _) in zip(xs, vs, pairs, strict=True)
                    ]
                if view.kind == JOIN:
                    s = SiteState(*join_state(self.init[i][0], xs, vs, x0_copy))
                    out[k, i] = (*s, 0.0, 0.0, 0.0)
                    new.append(s)
                    continue
                key = (i, view.n_live, len(xs))
                if key not in cache:
                    cache[key] = site_params(self.cfg, i, view.n_live, len(xs))
                old = state[i]
                assert old is not None  # an updating site has a state
                x_ref, v_ref = (neighbour_mean(xs), neighbour_mean(vs)) if xs else (old.x_copy, old.v_copy)
                s, f = step(cache[key], old, x_ref, v_ref, values[i](k), integrator)
                out[k, i] = (*s, *f)
                new.append(s)
            state = new
            xo_rows.append([s.x_copy if s else np.nan for s in state])
            vo_rows.append([s.v_copy if s else np.nan for s in state])
        return tuple(np.ascontiguousarray(out[:, :, c]) for c in range(7))

    def structure(self):
        """Per step, as arrays: each site's view kind, whom it couples (held, (rows, N-1, N)), and N_live."""
        n, mem, rows = self.n, self.mem, self.n_steps + 1
        kind = np.full((rows, n), IDLE, dtype=object)
        take = np.zeros((rows, n - 1, n), dtype=bool)
        n_live = np.ones((rows, n), dtype=np.int64)
        position = {(i, j): c for i in range(n) for c, j in enumerate(self.others[i])}
        for i in range(n):
            k = 1
            while k < rows:
                view = mem.view(i, k)
                end = min(mem.next_change(i, k), rows)
                kind[k:end, i] = view.kind
                n_live[k:end, i] = max(1, view.n_live)
                for s in view.senders:
                    take[k:end, position[(i, s)], i] = True
                k = end
        late = np.array([mem.late(i) for i in range(n)])
        raw = self.used[:, np.arange(n)[:, None], self.others].transpose(0, 2, 1)  # (rows, N-1, N)
        coupled = take & (~late[self.others.T][None, :, :] | (raw >= 0))
        return kind, coupled, n_live

    def arrays_members(self):
        """Long because it is :meth:`floats_members` on arrays: the coupled mask selects each site's
        held neighbours (excluded ones add 0.0, which changes no sum), the count divides, the mass
        and gain follow N_live and the count, joiners get their state from the same float code."""
        n, rows, integrator = self.n, self.n_steps + 1, self.integrator
        kind, coupled, n_live = self.structure()
        count = coupled.sum(axis=1)  # (rows, N)
        cols = [np.full((rows, n), np.nan) for _ in range(7)]
        xd, vd, xo, vo, fvc, ft, fh = cols
        first = live_rows(self.mem, 0)[0]
        for c, col in enumerate(cols[:4]):
            col[0] = np.where(first, np.array(self.init)[:, c], np.nan)
        for col in cols[4:]:
            col[0] = np.where(first, 0.0, np.nan)
        others_t = np.ascontiguousarray(self.others.T)
        gather_t = np.ascontiguousarray(self.gather.transpose(0, 2, 1))
        base = stacked_params(self.cfg)
        mass = float(self.cfg["svo"]["mass_kg"])
        k_t, b_t = float(self.cfg["coordination"]["stiffness"]), float(self.cfg["coordination"]["damping"])
        scheme = schemes.get(self.cfg["scheme"])
        x0_copy = float(self.cfg["svo"].get("x0_m", 0.0))
        drives = self.drive_rows()
        state = SiteState(xd[0].copy(), vd[0].copy(), xo[0].copy(), vo[0].copy())
        p, key = base, None
        for k in range(1, rows):
            cnt, live = count[k], n_live[k]
            if key is None or not (np.array_equal(cnt, key[0]) and np.array_equal(live, key[1])):
                # site_params' arithmetic, per site: g = the scheme's gain for its count, m_Oi = m_O / N_live
                g = np.array([scheme.coordination_gain(c) for c in cnt.tolist()])
                p = replace(base, copy_mass=mass / live, coordination_stiffness=g * k_t, coordination_damping=g * b_t)
                key = (cnt, live)
            held_k = coupled[k]
            idx = gather_t[k]
            raw_x, raw_v = xo[idx, others_t], vo[idx, others_t]
            if self.reckon:
                raw_x = dead_reckoned(raw_x, raw_v, k - idx, self.timestep)
            nb_x = np.where(held_k, raw_x, 0.0)
            nb_v = np.where(held_k, raw_v, 0.0)
            tot_x, tot_v = nb_x[0], nb_v[0]
            for c in range(1, n - 1):
                tot_x, tot_v = tot_x + nb_x[c], tot_v + nb_v[c]
            some = cnt > 0
            div = np.maximum(cnt, 1)
            x_ref = np.where(some, tot_x / div, state.x_copy)
            v_ref = np.where(some, tot_v / div, state.v_copy)
            new, forces = step(p, state, x_ref, v_ref, drives(k), integrator)
            updating = kind[k] == UPDATE
            state = SiteState(*(np.where(updating, a, np.nan) for a in new))
            forces = [np.where(updating, f, np.nan) for f in forces]
            for i in np.nonzero(kind[k] == JOIN)[0].tolist():
                self.join_into(state, forces, i, k, xo, vo, x0_copy)
            xd[k], vd[k], xo[k], vo[k] = state
            fvc[k], ft[k], fh[k] = forces
        return tuple(cols)

    def join_into(self, state: SiteState, forces: list, i: int, k: int, xo, vo, x0_copy: float) -> None:
        """Site i's join state at row k (floats, as in :meth:`floats_members`) into the stacked ``state``."""
        used = self.used[k, i].tolist()
        pairs = [(used[s], s) for s in self.mem.view(i, k).senders if held(self.mem.late(s), used[s])]
        xs = [float(xo[max(m, 0), s]) for m, s in pairs]
        vs = [float(vo[max(m, 0), s]) for m, s in pairs]
        for a, v in zip(state, join_state(self.init[i][0], xs, vs, x0_copy), strict=True):
            a[i] = v
        for f in forces:
            f[i] = 0.0
