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

from network.shim import link_schedule, used_steps
from peer.couplers import neighbour_mean
from peer.dynamics import SiteState, step
from peer.params import initial_state, n_steps as config_steps, stacked_params, users_of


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
    """The (n_steps+1, N, N) table of neighbour steps the seeded shim makes usable."""
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else n_steps
    table = np.full((n_steps + 1, n, n), -1, dtype=np.int64)
    for dst in range(n):
        for src in range(n):
            if src != dst:
                sched = link_schedule(cfg["network"], src, dst, n_steps + 1, cfg["rate_hz"])
                table[:, dst, src] = used_steps(sched, n_steps)
    return table


def simulate(cfg: Mapping[str, Any], used_step: np.ndarray | None = None, n_steps: int | None = None) -> Trace:
    """Run all N sites of a resolved config for ``n_steps`` updates (default duration_s · rate_hz).

    ``used_step``: (n_steps+1, N, N) table as in :class:`Trace`; default: the seeded shim's.
    Entries must satisfy -1 <= used_step[k, i, j] <= k-1 off the diagonal.
    """
    p = stacked_params(cfg)
    n = len(users_of(cfg))
    n_steps = config_steps(cfg) if n_steps is None else int(n_steps)
    if used_step is None:
        used_step = scheduled_used_steps(cfg, n_steps)
    used_step = np.asarray(used_step, dtype=np.int64)
    if used_step.shape != (n_steps + 1, n, n):
        raise ValueError(f"used_step must have shape {(n_steps + 1, n, n)}, got {used_step.shape}")
    integrator = cfg.get("integrator", "forward_euler")

    rows = n_steps + 1
    xd, vd, xo, vo, fvc, ft = (np.zeros((rows, n)) for _ in range(6))
    init = np.array([initial_state(cfg, i) for i in range(n)])
    xd[0], vd[0], xo[0], vo[0] = init.T
    # Column c of `others` is the c-th other site of each row, in ascending sender order,
    # the order a peer adds its neighbours in.
    others = np.array([[j for j in range(n) if j != i] for i in range(n)])
    rows_i = np.arange(n)[:, None]
    # The known initial copy state stands in for a neighbour not heard from yet (-1); it is row 0.
    gather = np.maximum(used_step[:, rows_i, others], 0)      # (rows, N, N-1)

    state = SiteState(xd[0].copy(), vd[0].copy(), xo[0].copy(), vo[0].copy())
    for k in range(1, rows):
        idx = gather[k]
        nb_x = xo[idx, others]
        nb_v = vo[idx, others]
        x_ref = neighbour_mean([nb_x[:, c] for c in range(n - 1)])
        v_ref = neighbour_mean([nb_v[:, c] for c in range(n - 1)])
        state, forces = step(p, state, x_ref, v_ref, integrator)
        xd[k], vd[k], xo[k], vo[k] = state
        fvc[k], ft[k] = forces
    t = np.arange(rows) / float(cfg["rate_hz"])
    return Trace(t, xd, vd, xo, vo, fvc, ft, used_step.copy())
