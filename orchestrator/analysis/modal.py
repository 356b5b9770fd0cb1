"""The exact spectrum of a symmetric closed loop, mode by mode: N identical users behind links of one
delay d split into one single-site loop per eigenvalue of the coupling, each 4 + 2(d − 1) states
whatever N.

A mean-coupled scheme (peer.model.schemes.mean: ``modal = True``) pulls each copy toward the
mean of the others' delayed copies, x_Od,i = (1/(N−1)) Σ_{j≠i} x_Oj(k−d): the coupling matrix
M = (J − I)/(N − 1) (J all ones). Its eigenvalues are μ = 1 (the common mode, the vector of ones)
and μ = −1/(N−1) (the N − 1 difference modes). With every site's parameters equal, the closed
loop is A = I⊗A₀ + M⊗A₁ (A₀ a site with its neighbours' messages held at 0, A₁ what the
neighbour mean adds), so its spectrum is the union of the spectra of A₀ + μA₁: the single site
whose neighbour mean is μ times its own message of d steps ago (:func:`mode_matrix`, probed
from the scheme's own update as orchestrator.analysis.linear does). The eigenvalues are the full
matrix's (tests/test_modal.py: the spectral radius to 1e-9 on every small case), at a cost
independent of N.

Detected, not declared (:func:`symmetry`): every live site's parameters equal, every link among
them of one delay. Anything else (per-user overrides, hands on some users only, per-link
delays, a scheme without ``modal``) goes to the full matrix.
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.couplers import dead_reckoned
from haptic_coop.peer.model.dynamics import SiteState
from haptic_coop.peer.model.params import SiteParams, site_params

__all__ = ["Mode", "Symmetry", "mode_gains", "mode_matrix", "mode_size", "symmetry", "translation"]


class Symmetry(NamedTuple):
    """A symmetric phase: its N live sites' common parameters and their one link delay [steps]."""

    n: int
    site: SiteParams
    delay: int


class Mode(NamedTuple):
    """One mode of the coupling: its eigenvalue μ and how many of the N it stands for."""

    gain: float
    multiplicity: int
    common: bool  # the vector of ones: where uniform translation lives


def symmetry(cfg: Mapping[str, Any], live: Sequence[int], delays: np.ndarray | int) -> Symmetry | None:
    """The phase's symmetry if it has one (module docstring), else None. ``delays``: the live sites'
    (N, N) link delays in steps, or the one delay of every link."""
    n = len(live)
    if n < 2 or not getattr(schemes.get(cfg["scheme"]), "modal", False):
        return None
    if isinstance(delays, (int, np.integer)):
        delay = int(delays)
    else:
        off = delays[~np.eye(n, dtype=bool)]
        if (off != off[0]).any():
            return None
        delay = int(off[0])
    first = site_params(cfg, live[0], n, n - 1)
    if any(site_params(cfg, i, n, n - 1) != first for i in live[1:]):
        return None
    return Symmetry(n, first, delay)


def mode_gains(n: int) -> list[Mode]:
    """The eigenvalues of the mean coupling (J − I)/(N − 1): 1 once, −1/(N − 1) N − 1 times."""
    return [Mode(1.0, 1, True), Mode(-1.0 / (n - 1), n - 1, False)]


def mode_matrix(scheme: Any, p: SiteParams, delay: int, gain: float, *, reckon: bool, integrator: str) -> np.ndarray:
    """A₀ + μA₁ (n, n), n = 4 + 2(d − 1): one site whose neighbour mean is ``gain`` (μ) times its own
    message of ``delay`` (d) steps ago, derived by probing the scheme's update. The state: x_HD,
    ẋ_HD, x_O, ẋ_O, then the message (x_O, ẋ_O) of each lag 1 … d − 1 (linear.probed_matrix's
    layout for one site)."""
    fields, message_fields = len(SiteState._fields), len(scheme.message_fields)
    size = mode_size(scheme, delay)
    probes = np.eye(size)
    state = SiteState(*(probes[f] for f in range(fields)))

    def sent(lag: int) -> tuple:
        if lag == 0:
            return tuple(scheme.message(state))
        start = fields + message_fields * (lag - 1)
        return tuple(probes[start + f] for f in range(message_fields))

    x, v = (gain * value for value in sent(delay - 1)[:2])
    if reckon:
        x = dead_reckoned(x, v, delay, p.timestep)
    new, _ = scheme.update(p, state, [x], [v], np.zeros(size), integrator)
    a = np.zeros((size, size))
    for f in range(fields):
        a[f] = new[f]
    for lag in range(1, delay):  # the delay line shifts by one step
        start = fields + message_fields * (lag - 1)
        for f, value in enumerate(sent(lag - 1)):
            a[start + f] = value
    return a


def mode_size(scheme: Any, delay: int) -> int:
    """The states of one mode: a site's fields, then its message of each lag 1 … d − 1."""
    return len(SiteState._fields) + len(scheme.message_fields) * (delay - 1)


def translation(delay: int) -> np.ndarray:
    """The common mode's uniform translation (n,): every position 1 (delay line included), velocities 0; unit norm."""
    t = np.zeros(4 + 2 * (delay - 1))
    t[[0, 2]] = 1.0
    t[4::2] = 1.0
    return t / np.linalg.norm(t)
