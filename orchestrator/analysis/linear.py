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

__all__ = ["probed_matrix", "probed_node_matrix"]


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


def node_lines(scheme: Any, terms: Any, n: int) -> list[tuple[int, int]]:
    """The directed lines (sender, receiver) of n nodes under a stateful scheme, ascending: its own
    (``lines``: a star for a server) or every pair. Lines come in both directions: a node sends
    back along each line it receives on."""
    if hasattr(scheme, "lines"):
        return sorted(scheme.lines(terms, n))
    return [(s, r) for s in range(n) for r in range(n) if s != r]


def node_channels(scheme: Any, terms: Any, n: int) -> tuple[list[tuple[int, int]], dict[tuple[int, int], int], int]:
    """(the lines, per line the delay line it reads, how many delay lines): a per-receiver scheme's
    messages differ per line, one delay line each; a broadcast one's are the same for every
    receiver, one delay line per sender (receivers read it at their own lags)."""
    pairs = node_lines(scheme, terms, n)
    if getattr(scheme, "per_receiver", False):
        return pairs, {pair: c for c, pair in enumerate(pairs)}, len(pairs)
    senders = sorted({s for s, _ in pairs})
    return pairs, {(s, r): senders.index(s) for s, r in pairs}, len(senders)


def probed_node_matrix(
    scheme: Any, terms: Any, sites: Sequence[SiteParams], delays: np.ndarray, *, integrator: str
) -> np.ndarray:
    """A (n, n) of N sites under a ``stateful`` scheme (its ``linear_step``), derived by probing.

    The state: per site its state's fields, then the node's linear state (``linear_node``), each
    block N long in site order; then per lag 0 … D−1 the messages of the directed lines s→r
    (r ≠ s, ascending s then r; of each sender for a broadcast scheme: :func:`node_channels`),
    ``linear_fields`` of each pair, one block per field. A message
    is a product of its update, not a function of the state after it, so lag 0 (this step's) is
    state too: the link j→i of d steps delivers to the update producing k+1 the message of step
    k+1−d, lag d−1. ``terms``: the scheme's for these sites (a phase's: ``phase_terms``)."""
    n = len(sites)
    fields = len(SiteState._fields)
    node_size = scheme.linear_node(n)
    n_fields = scheme.linear_fields(terms)
    pairs, line, channels = node_channels(scheme, terms, n)
    max_delay = max([1, *(int(delays[r, s]) for s, r in pairs)])
    base = (fields + node_size) * n
    size = base + max_delay * n_fields * channels
    probes = np.eye(size)
    zero = np.zeros(size)

    def message(lag: int, f: int, s: int, r: int) -> int:
        return base + (lag * n_fields + f) * channels + line[s, r]

    a = np.zeros((size, size))
    for i, p in enumerate(sites):
        state = SiteState(*(probes[f * n + i] for f in range(fields)))
        node = [probes[(fields + q) * n + i] for q in range(node_size)]
        received = []
        for j in range(n):
            if (j, i) in line:
                lag = int(delays[i, j]) - 1
                position = probes[message(lag, 1, j, i)] if n_fields > 1 else zero
                received.append((j, probes[message(lag, 0, j, i)], position))
        new, new_node, sent = scheme.linear_step(p, terms, state, node, received, integrator)
        for f in range(fields):
            a[f * n + i] = new[f]
        for q in range(node_size):
            a[(fields + q) * n + i] = new_node[q]
        for (j, _, _), pair in zip(received, sent, strict=True):
            for f in range(n_fields):
                a[message(0, f, i, j)] = pair[f]
    for lag in range(1, max_delay):  # the delay line shifts by one step
        for c in range(channels):
            for f in range(n_fields):
                row = base + (lag * n_fields + f) * channels + c
                a[row, row - n_fields * channels] = 1.0
    return a
