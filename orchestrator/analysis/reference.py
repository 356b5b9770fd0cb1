"""The in-process reference simulator: all N sites stepped together, vectorised with numpy.

It calls exactly the step code a peer process calls (peer.dynamics.step, peer.couplers),
with arrays of shape (N,) in place of floats, so a distributed run can be checked against
it to the last bit. Which neighbour state each site uses at each update comes from a
``used_step`` table: from the seeded shim (what the network should have done) or from the
peers' own records (a replay of what they did).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from network.shim.schedule import link_schedule, used_steps
from peer.model.couplers import neighbour_mean
from peer.model.dynamics import SiteState, step
from peer.model.params import initial_state, site_params, stacked_params, users_of
from peer.model.params import n_steps as config_steps


@dataclass
class Trace:
    """A run's trajectories, rows = states 0 … n_steps, columns = users.

    x_device, v_device, x_copy, v_copy: (n_steps+1, N)  [m, m/s]
    f_coupling, f_coordination: (n_steps+1, N) [N], forces applied in the update that
        produced the row (row 0, the initial state, holds zeros)
    used_step: (n_steps+1, N, N) int64, [k, i, j] = step of site j's state that site i
        used in the update producing state k; -1 if none had arrived yet (the known
        initial state was used) and on the diagonal
    t_s: (n_steps+1,) time of each row [s]
    """

    t_s: np.ndarray
    x_device: np.ndarray
    v_device: np.ndarray
    x_copy: np.ndarray
    v_copy: np.ndarray
    f_coupling: np.ndarray
    f_coordination: np.ndarray
    used_step: np.ndarray

    @property
    def n_users(self) -> int:
        return self.x_copy.shape[1]

    @property
    def n_steps(self) -> int:
        return self.x_copy.shape[0] - 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def scheduled_used_steps(cfg: Mapping[str, Any], n_steps: int | None = None) -> np.ndarray:
    """The (n_steps+1, N, N) table of neighbour steps the seeded shim makes usable.

    The links are scheduled over the whole run, as the peers schedule them, even for a
    shorter table: with netem's slots a message's departure depends on the messages after
    it (they share slots), so a shorter schedule could end differently."""
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else n_steps
    horizon = max(config_steps(cfg), n_steps)
    table = np.full((n_steps + 1, n, n), -1, dtype=np.int64)
    for dst in range(n):
        for src in range(n):
            if src != dst:
                sched = link_schedule(cfg["network"], src, dst, horizon + 1, cfg["rate_hz"])
                table[:, dst, src] = used_steps(sched, n_steps)
    return table


def simulate(
    cfg: Mapping[str, Any], used_step: np.ndarray | None = None, n_steps: int | None = None, *, backend: str = "auto"
) -> Trace:
    """Run all N sites of a resolved config for ``n_steps`` updates (default duration_s · rate_hz).

    ``used_step``: (n_steps+1, N, N) table as in :class:`Trace`; default: the seeded shim's.
    Entries must satisfy -1 <= used_step[k, i, j] <= k-1 off the diagonal.
    ``backend``: "floats" steps each site with Python floats, exactly as a peer does;
    "arrays" steps all sites at once on (N,) arrays; "auto" picks the faster for N (floats
    up to FLOAT_BACKEND_MAX_USERS). The results are bit-identical: IEEE arithmetic is elementwise.
    """
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else int(n_steps)
    if used_step is None:
        used_step = scheduled_used_steps(cfg, n_steps)
    used_step = np.asarray(used_step, dtype=np.int64)
    if used_step.shape != (n_steps + 1, n, n):
        raise ValueError(f"used_step must have shape {(n_steps + 1, n, n)}, got {used_step.shape}")
    if backend == "auto":
        backend = "floats" if n <= FLOAT_BACKEND_MAX_USERS else "arrays"
    if backend not in ("floats", "arrays"):
        raise ValueError(f"backend must be 'auto', 'floats' or 'arrays', got {backend!r}")
    integrator = cfg.get("integrator", "forward_euler")

    # Column c of `others` is the c-th other site of each row, in ascending sender order,
    # the order a peer adds its neighbours in.
    others = np.array([[j for j in range(n) if j != i] for i in range(n)])
    # The known initial copy state stands in for a neighbour not heard from yet (-1); it is row 0.
    gather = np.maximum(used_step[:, np.arange(n)[:, None], others], 0)  # (rows, N, N-1)
    # Fast path: at almost every update every site uses one and the same step m of every neighbour
    # (a constant delay): then the neighbour values are a slice of one stored row.
    first = gather[:, :1, :1]
    same_step = np.where((gather == first).all(axis=(1, 2)), gather[:, 0, 0], -1)
    init = [initial_state(cfg, i) for i in range(n)]
    run = _run_floats if backend == "floats" else _run_arrays
    xd, vd, xo, vo, fvc, ft = run(cfg, n, n_steps, init, gather, same_step, others, integrator)
    t = np.arange(n_steps + 1) / float(cfg["rate_hz"])
    return Trace(t, xd, vd, xo, vo, fvc, ft, used_step.copy())


# Measured crossover (bench_model): per-site float calls win up to about N = 5.
FLOAT_BACKEND_MAX_USERS = 5


def _run_floats(cfg, n, n_steps, init, gather, same_step, others, integrator):
    """Every site stepped on its own with Python floats, the peer's exact call sequence."""
    params = [site_params(cfg, i) for i in range(n)]
    state = [SiteState(*s) for s in init]
    # One flat list of floats, 6 per site per step (x_HD, v_HD, x_O, v_O, F_VC, F_T):
    # numpy converts a flat float list far faster than nested tuples.
    out = [v for s in state for v in (*s, 0.0, 0.0)]
    xo_rows = [[s.x_copy for s in state]]
    vo_rows = [[s.v_copy for s in state]]
    same = same_step.tolist()
    others_list = others.tolist()
    sites = list(zip(range(n), params, strict=False))
    extend = out.extend
    for k in range(1, n_steps + 1):
        m = same[k]
        new_states = []
        if m >= 0:
            rx, rv = xo_rows[m], vo_rows[m]
            for i, p in sites:
                s, f = step(
                    p, state[i], neighbour_mean(rx[:i] + rx[i + 1 :]), neighbour_mean(rv[:i] + rv[i + 1 :]), integrator
                )
                new_states.append(s)
                extend(s)
                extend(f)
        else:
            g = gather[k].tolist()
            for i, p in sites:
                pairs = list(zip(g[i], others_list[i], strict=False))
                s, f = step(
                    p,
                    state[i],
                    neighbour_mean([xo_rows[u][j] for u, j in pairs]),
                    neighbour_mean([vo_rows[u][j] for u, j in pairs]),
                    integrator,
                )
                new_states.append(s)
                extend(s)
                extend(f)
        state = new_states
        xo_rows.append([s[2] for s in new_states])
        vo_rows.append([s[3] for s in new_states])
    table = np.array(out).reshape(n_steps + 1, n, 6)
    return tuple(np.ascontiguousarray(table[:, :, c]) for c in range(6))


def _run_arrays(cfg, n, n_steps, init, gather, same_step, others, integrator):
    """All sites at once on (N,) arrays; the neighbour mean adds rows of an (N-1, N) gather in sender order."""
    p = stacked_params(cfg)
    rows = n_steps + 1
    xd, vd, xo, vo, fvc, ft = (np.zeros((rows, n)) for _ in range(6))
    xd[0], vd[0], xo[0], vo[0] = np.array(init).T
    others_t = np.ascontiguousarray(others.T)  # (N-1, N): [c, i] = c-th other of site i
    gather_t = np.ascontiguousarray(gather.transpose(0, 2, 1))  # (rows, N-1, N)
    state = SiteState(xd[0].copy(), vd[0].copy(), xo[0].copy(), vo[0].copy())
    for k in range(1, rows):
        m = same_step[k]
        if m >= 0:
            nb_x, nb_v = xo[m][others_t], vo[m][others_t]
        else:
            idx = gather_t[k]
            nb_x, nb_v = xo[idx, others_t], vo[idx, others_t]
        state, forces = step(p, state, neighbour_mean(nb_x), neighbour_mean(nb_v), integrator)
        xd[k], vd[k], xo[k], vo[k] = state
        fvc[k], ft[k] = forces
    return xd, vd, xo, vo, fvc, ft
