"""The mean-coupled family: each SVO copy is pulled by one coordination coupler toward the mean of
the other copies it holds, with a gain g that depends on how many it holds.

    F_T = g K_T (x_O - x_Od) + g B_T (ẋ_O - ẋ_Od),   x_Od = mean of the received copies (eqs. 10-15)

``traditional`` (the paper's S_1N) couples each copy to every other one: N-1 couplers, whose sum
is g = N-1 times one coupler to their mean. ``averaged`` (S_2N) couples it once to that mean:
g = 1 whatever N. A message carries the sender's copy state (x_O, ẋ_O) to every other user.

The family's linear model (:func:`linear_model`, what the exact analysis takes): the state of N
sites is (x_HD, ẋ_HD, x_O, ẋ_O) per site, then the messages of the last D−1 steps, D the longest
link delay in steps (:func:`layout`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar, Sequence

import numpy as np

from haptic_coop.peer.model.couplers import neighbour_mean
from haptic_coop.peer.model.dynamics import SiteState, StepForces, step
from haptic_coop.peer.model.membership import join_state
from haptic_coop.peer.model.params import SiteParams


@dataclass(frozen=True)
class MeanCoupled:
    """One scheme of the family: its name in configs, the paper's symbol, a line on what it is,
    and its gain g(n) for a copy coupled to n >= 1 others."""

    name: str
    symbol: str  # the paper's name for it, S_1N or S_2N (N: the number of users)
    description: str
    gain: Callable[[int], float]
    # The update is elementwise (+ - * / only), so it steps every site at once on (N,) arrays too,
    # bit for bit as site by site (the reference's arrays backend).
    vectorized: ClassVar[bool] = True
    # The update depends on the received copies through their mean only (linear and symmetric), so
    # a phase of equal users behind one delay splits into modes (orchestrator.analysis.modal).
    modal: ClassVar[bool] = True

    def coordination_gain(self, n_coupled: int) -> float:
        """g for a copy coupled to ``n_coupled`` other copies; 0 when it holds none (no force)."""
        if n_coupled <= 0:
            return 0.0
        return float(self.gain(n_coupled))

    def update(
        self, p: SiteParams, state: SiteState, xs: Sequence, vs: Sequence, drive, integrator: str
    ) -> tuple[SiteState, StepForces]:
        """One copy's update from the copies it holds, ``xs`` [m] and ``vs`` [m/s] in sender order
        (floats; or, for every site at once, (N-1, N) arrays): the coupler toward their mean
        (``p`` carries the gain for their count); with none held, no coordination force."""
        if len(xs):
            return step(p, state, neighbour_mean(xs), neighbour_mean(vs), drive, integrator)
        return step(p, state, state.x_copy, state.v_copy, drive, integrator)

    def join(self, x0_device: float, x0_copy: float, xs: Sequence[float], vs: Sequence[float]) -> SiteState:
        """A joiner's first state: its device at rest at ``x0_device``, its copy at the mean of the
        copies it holds (at rest at ``x0_copy``, svo.x0_m, if it holds none)."""
        return SiteState(*join_state(x0_device, xs, vs, x0_copy))

    # What a message carries, in order: the sender's copy state.
    message_fields: ClassVar[tuple[str, ...]] = ("x_copy", "v_copy")

    def message(self, state: SiteState) -> tuple:
        """The message a site sends after an update: its copy's (x_O [m], ẋ_O [m/s])."""
        return (state.x_copy, state.v_copy)

    def linear_model(self, sites: Sequence[SiteParams], delays: np.ndarray, *, reckon: bool, integrator: str):
        """The state matrix A (n, n) of N sites coupled by this scheme, written out: s[k+1] = A s[k]
        with zero drives. ``sites``: each site's parameters (its gain for N−1 coupled, m_O / N);
        ``delays``: (N, N) link delays in steps, [i, j] of link j→i (diagonal 0); ``reckon``: the
        stale positions are dead-reckoned (network.stale: extrapolate). Rows in :func:`layout`'s order."""
        n = len(sites)
        max_delay = max(1, int(delays.max()) if delays.size else 1)
        size, xd, vd, xo, vo, lagged = layout(n, max_delay)
        f_vc, f_t, f_h = _force_rows(sites, delays, size, lagged, reckon)
        eye = np.eye(size)
        a = np.zeros((size, size))
        for i, p in enumerate(sites):
            a_device = (f_h[i] - f_vc[i] - p.device_damping * eye[vd[i]]) / p.device_mass
            a_copy = (f_vc[i] - f_t[i] - p.svo_damping * eye[vo[i]]) / p.copy_mass
            a[vd[i]] = eye[vd[i]] + p.timestep * a_device
            a[vo[i]] = eye[vo[i]] + p.timestep * a_copy
            if integrator == "semi_implicit_euler":
                a[xd[i]] = eye[xd[i]] + p.timestep * a[vd[i]]
                a[xo[i]] = eye[xo[i]] + p.timestep * a[vo[i]]
            else:
                a[xd[i]] = eye[xd[i]] + p.timestep * eye[vd[i]]
                a[xo[i]] = eye[xo[i]] + p.timestep * eye[vo[i]]
        for lag in range(1, max_delay):
            src_x, src_v = lagged(lag - 1)
            dst_x, dst_v = lagged(lag)
            a[dst_x, src_x] = 1.0
            a[dst_v, src_v] = 1.0
        return a


def layout(n_users: int, max_delay: int):
    """(size, x_HD, ẋ_HD, x_O, ẋ_O index arrays (N,), lagged): the state vector's blocks, each N long
    in site order, x_HD, ẋ_HD, x_O, ẋ_O, then the messages (x_O, ẋ_O) of lag 1 … D−1;
    ``lagged(l)`` gives the (x_O, ẋ_O) indices of lag l (0: the current state's)."""
    n = n_users
    base = np.arange(n)
    xd, vd, xo, vo = (b * n + base for b in range(4))

    def copy_lagged(lag: int):
        if lag == 0:
            return xo, vo
        start = 4 * n + 2 * n * (lag - 1)
        return start + base, start + n + base

    size = 4 * n + 2 * n * (max_delay - 1)
    return size, xd, vd, xo, vo, copy_lagged


def _force_rows(sites, d: np.ndarray, size: int, lagged, reckon: bool):
    """F_VC, F_T and a hand's state-dependent F_h of every site as row vectors over the state, (N, n) each [N]."""
    n = len(sites)
    _, xd, vd, xo, vo, _ = layout(n, max(1, int(d.max()) if d.size else 1))
    f_vc = np.zeros((n, size))  # F_VC [N]
    f_t = np.zeros((n, size))  # F_T  [N]
    f_h = np.zeros((n, size))  # F_h of a hand, its state-dependent part −K_h x_HD − B_h ẋ_HD [N]
    for i, p in enumerate(sites):
        f_vc[i, xd[i]] += p.coupling_stiffness
        f_vc[i, xo[i]] -= p.coupling_stiffness
        f_vc[i, vd[i]] += p.coupling_damping
        f_vc[i, vo[i]] -= p.coupling_damping
        f_h[i, xd[i]] -= p.hand_stiffness
        f_h[i, vd[i]] -= p.hand_damping
        f_t[i, xo[i]] += p.coordination_stiffness
        f_t[i, vo[i]] += p.coordination_damping
        for j in range(n):
            if j != i:
                # x_Od is the mean of the N-1 received copies, each d_ij - 1 steps older than step k;
                # dead reckoning (network.stale: extrapolate) adds d_ij·T·ẋ_Oj to each position.
                lag_x, lag_v = lagged(int(d[i, j]) - 1)
                reckoned = p.coordination_stiffness * int(d[i, j]) * p.timestep if reckon else 0.0
                f_t[i, lag_x[j]] -= p.coordination_stiffness / (n - 1)
                f_t[i, lag_v[j]] -= (p.coordination_damping + reckoned) / (n - 1)
    return f_vc, f_t, f_h
