"""A scheme's linear model derived from its own update: probe it with unit vectors, all at once.

With constant link delays and zero drives the closed loop is s[k+1] = A s[k]; column c of A is
the next state from the unit state e_c. :func:`probed_matrix` gets every column in one pass: each
state variable is an array over the n probes (a row of the identity), and the scheme's update,
elementwise like every update of peer/model, steps all probes at once. The matrix therefore says
exactly what the step says: it cannot drift from it (tests/test_schemes.py compares it with the
matrix a scheme writes out, where it does).

The state vector is the scheme's: per site its state's fields (peer.model.dynamics.SiteState),
then per lag 1 … D−1 the fields of the messages sent that many steps ago (``message_fields``),
each block N long in site order. A link j→i of d steps delivers to the update producing k+1 the
message of step k+1−d, that is lag d−1 (lag 0: computed from the current state); with dead
reckoning (``reckon``) its position is carried d steps on.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from haptic_coop.peer.model.couplers import dead_reckoned
from haptic_coop.peer.model.dynamics import SiteState
from haptic_coop.peer.model.params import SiteParams

__all__ = ["probed_matrix"]


def probed_matrix(
    scheme: Any, sites: Sequence[SiteParams], delays: np.ndarray, *, reckon: bool, integrator: str
) -> np.ndarray:
    """A (n, n) of N sites under ``scheme`` (its ``update`` and ``message``), derived by probing.

    ``sites``: each live site's parameters; ``delays``: (N, N) link delays in steps, [i, j] of link
    j→i (diagonal 0); ``reckon``: network.stale is extrapolate; ``integrator``: the config's."""
    n = len(sites)
    fields, message_fields = len(SiteState._fields), len(scheme.message_fields)
    max_delay = max(1, int(delays.max()) if delays.size else 1)
    size = fields * n + message_fields * n * (max_delay - 1)
    probes = np.eye(size)  # row c: state variable c over the n probes (probe c has it 1, all else 0)
    states = [SiteState(*(probes[f * n + i] for f in range(fields))) for i in range(n)]

    def sent(j: int, lag: int) -> tuple:
        if lag == 0:
            return tuple(scheme.message(states[j]))
        start = fields * n + message_fields * n * (lag - 1)
        return tuple(probes[start + f * n + j] for f in range(message_fields))

    a = np.zeros((size, size))
    zero = np.zeros(size)
    for i, p in enumerate(sites):
        others = [j for j in range(n) if j != i]
        received = [sent(j, int(delays[i, j]) - 1) for j in others]
        xs, vs = [m[0] for m in received], [m[1] for m in received]
        if reckon:
            xs = [dead_reckoned(x, v, int(delays[i, j]), p.timestep) for x, v, j in zip(xs, vs, others, strict=True)]
        new, _ = scheme.update(p, states[i], xs, vs, zero, integrator)
        for f in range(fields):
            a[f * n + i] = new[f]
    for lag in range(1, max_delay):  # the delay line shifts by one step
        start = fields * n + message_fields * n * (lag - 1)
        for j in range(n):
            for f, value in enumerate(sent(j, lag - 1)):
                a[start + f * n + j] = value
    return a
