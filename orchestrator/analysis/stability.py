"""Exact stability of the closed loop, and the time-domain check of it.

With a constant delay the N sites form one linear time-invariant discrete-time system
s[k+1] = A s[k] + B u[k] (u: the users' drives, forces or hand targets, irrelevant to
stability). Its state per site is (x_HD, ẋ_HD, x_O, ẋ_O), followed by a delay line holding
the copy states of the last D-1 steps, D the longest link delay in steps
(network.shim.delay_steps). The update producing state k+1 uses a neighbour's copy state
of step k+1-d (d = 1: step k). A hand (F_h = K_h (x_t − x_HD) − B_h ẋ_HD) adds its spring
and damper to the device's row.

Uniform translation of every position is an equilibrium direction when no hand pins a
device (no coupler feels it), so A then has the eigenvalue 1 with eigenvector "all
positions 1, all velocities 0"; it is deflated exactly before the spectral radius is
taken. With a hand stiffness K_h > 0 that mode is gone (the hand holds the position) and
the whole spectrum counts.

Membership changes (peer.model.membership) make the loop piecewise LTI: one matrix per
phase of live sites (copy mass m_O / N_live, gains of N_live); a config is stable iff every
phase is (:func:`phase_verdicts`).

Public API:
    state_matrix(cfg, live) -> (n, n) array, input_vector(cfg, user, live) -> (n,) array
    translation_mode(cfg, live) -> (n,) array
    spectral_radius(cfg) -> float (the worst phase), phase_verdicts(cfg) -> list of dicts
    is_stable(cfg) -> bool
    diverges(trace) -> bool, simulate_stable(cfg) -> bool, trace_verdict(cfg, trace) -> (bool, str),
    window_against(cfg, lockstep) -> str
    boundary(cfg, vary, method, resolution) -> Boundary
    grid_search(cfg, vary, step) -> GridResult

``cfg`` is always a resolved config dict (orchestrator.config.resolved); nothing here
mutates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from haptic_coop.network.shim.schedule import delay_steps, link_conditions, playout_steps
from haptic_coop.orchestrator.analysis import delayline, modal
from haptic_coop.orchestrator.analysis.bisection import bisect_geometric
from haptic_coop.orchestrator.analysis.linear import node_channels, probed_matrix, probed_node_matrix
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.dynamics import SiteState
from haptic_coop.peer.model.membership import Phase, constant, membership
from haptic_coop.peer.model.params import n_steps, site_params, users_of
from haptic_coop.peer.model.profiles import drive
from haptic_coop.peer.model.schemes.mean import layout

VARIABLES = ("svo.mass_kg", "coordination.stiffness", "coupling.stiffness")
METHODS = ("eigen", "simulate")
# Which side of the boundary is stable: a lighter SVO copy or a stiffer coordination
# coupler both raise the loop gain T·K/m until the Nyquist mode leaves the unit circle.
# The device coupler K_VC likewise (centralized: the only coupler, across the round trip).
STABLE_SIDE = {"svo.mass_kg": "above", "coordination.stiffness": "below", "coupling.stiffness": "below"}
UNITS = {"svo.mass_kg": "kg", "coordination.stiffness": "N/m", "coupling.stiffness": "N/m"}  # of VARIABLES
_TRANSLATION_TOL = 1e-9
# The limit of a dense eigenvalue solve is memory, not a count: it holds about four n × n float64
# arrays (the matrix, the deflation's reflection and product, LAPACK's copy), and 1 GiB of them
# is 5792 states (about 1.5 min of O(n³) here: 1632 states take 2 s).
DENSE_MEMORY_BYTES = 1 << 30
_DENSE_ARRAYS = 4
_PROBE_ARRAYS = 2  # building a state matrix: the probes and the matrix
MAX_STATES = int((DENSE_MEMORY_BYTES / (8 * _DENSE_ARRAYS)) ** 0.5)


# ---------------------------------------------------------------- the state matrix


def link_delay_steps(cfg: Mapping[str, Any]) -> np.ndarray:
    """(N, N) int array, [i, j] = delay of link j→i in steps; diagonal 0.

    Nominal: the link's conditions at t = 0 (network defaults refined by ``network.links``,
    as the shim resolves them), jitter and loss ignored; a jitter buffer (``network.playout_ms``)
    longer than the delay sets it.
    """
    n = len(users_of(cfg))
    net = cfg["network"]
    uniform = uniform_delay_steps(cfg)
    if uniform is not None:  # every link the defaults' (not N² lookups at N = 1000)
        d = np.full((n, n), uniform, dtype=np.int64)
        np.fill_diagonal(d, 0)
        return d
    delay_ms = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j:
                delay_ms[i, j] = float(link_conditions(net, j, i)[0][2]["delay_ms"])
    d = np.maximum(delay_steps(delay_ms, float(cfg["rate_hz"])), playout_steps(cfg["network"], float(cfg["rate_hz"])))
    np.fill_diagonal(d, 0)
    return d


def uniform_delay_steps(cfg: Mapping[str, Any]) -> int | None:
    """The one delay [steps] of every link when no ``network.links`` or ``network.schedule`` entry
    singles one out (as :func:`link_delay_steps` would give each), else None."""
    net = cfg["network"]
    if net.get("links") or net.get("schedule"):
        return None
    rate = float(cfg["rate_hz"])
    delay_ms = float(link_conditions(net, 0, 1)[0][2]["delay_ms"])
    return max(int(delay_steps(delay_ms, rate)), playout_steps(net, rate))


def max_delay_steps(cfg: Mapping[str, Any], live=None) -> int:
    """The longest link delay [steps] among the ``live`` sites (default all), at least 1: from the
    one delay of a uniform network without the (N, N) matrix (800 MB at N = 10 000)."""
    uniform = uniform_delay_steps(cfg)
    if uniform is not None:
        return max(1, uniform)
    return _max_delay(_live_delays(cfg, _live(cfg, live)))


def _phase_delays(cfg: Mapping[str, Any], live: list[int]) -> np.ndarray | int:
    """The live sites' link delays for the modal check: the one delay of a uniform network (no
    (N, N) matrix at N = 10 000), else the matrix."""
    uniform = uniform_delay_steps(cfg)
    return uniform if uniform is not None else _live_delays(cfg, live)


def _live(cfg: Mapping[str, Any], live) -> list[int]:
    return list(range(len(users_of(cfg)))) if live is None else sorted(int(i) for i in live)


def _live_delays(cfg: Mapping[str, Any], live: list[int]) -> np.ndarray:
    """Link delays in steps among the ``live`` sites, (N_live, N_live); the delay line is at least 1 long."""
    return link_delay_steps(cfg)[np.ix_(live, live)]


def _max_delay(d: np.ndarray) -> int:
    return max(1, int(d.max()) if d.size else 1)


def state_matrix(cfg: Mapping[str, Any], live=None, *, derived: bool = False) -> np.ndarray:
    """The discrete-time state matrix A of the whole closed loop, shape (n, n), n = 4N + 2N(D-1).

    ``live``: the sites taking part (a membership phase; default every user): N = their
    count, in ascending order, each copy m_O / N, gains of N (site_params). Row blocks (each N
    long, site order): x_HD [m], ẋ_HD [m/s], x_O [m], ẋ_O [m/s], then for lag l = 1 … D-1
    the copy position and velocity of step k-l. Per-user device and coupling overrides,
    hands (K_h, B_h), every scheme, both integrators (config key ``integrator``), per-link
    delays (``network.links``) and dead reckoning of the neighbours' states (``network.stale``)
    are honoured. Jitter, loss and schedules are not LTI and are ignored (nominal delays).

    The scheme's own linear model where it provides one (``linear_model``), else, or with
    ``derived``, the matrix derived by probing the scheme's update with unit vectors
    (orchestrator.analysis.linear): the two agree (tests/test_schemes.py).
    """
    live = _live(cfg, live)
    n = len(live)
    sites = [site_params(cfg, i, n, n - 1) for i in live]
    d = _live_delays(cfg, live)
    scheme = schemes.get(cfg["scheme"])
    integrator = cfg.get("integrator", "forward_euler")
    reckon = cfg["network"].get("stale", "hold") == "extrapolate"
    if getattr(scheme, "stateful", False):
        return probed_node_matrix(scheme, node_terms(cfg, live), sites, d, integrator=integrator)
    if derived or not hasattr(scheme, "linear_model"):
        return probed_matrix(scheme, sites, d, reckon=reckon, integrator=integrator)
    return scheme.linear_model(sites, d, reckon=reckon, integrator=integrator)


def input_vector(cfg: Mapping[str, Any], user: int, live=None) -> np.ndarray:
    """B: the change of the next state per unit of ``user``'s drive, (n,), so s[k+1] = A s[k] + B u[k].

    The drive is the user's force F_h [N], or for a hand its target x_t [m] (entering as
    K_h x_t). Its device velocity row gets T/m_HD (times K_h for a hand); with the
    semi-implicit integrator the position row too, T²/m_HD.
    """
    live = _live(cfg, live)
    n = len(live)
    size, xd, vd, _, _, _ = layout(n, max_delay_steps(cfg, live))
    p = site_params(cfg, user, n, n - 1)
    gain = p.hand_stiffness if p.hand else 1.0
    b = np.zeros(size)
    at = live.index(user)
    b[vd[at]] = p.timestep * gain / p.device_mass
    if cfg.get("integrator", "forward_euler") == "semi_implicit_euler":
        b[xd[at]] = p.timestep * b[vd[at]]
    return b


def frequency_response(cfg: Mapping[str, Any], user: int, output: np.ndarray, frequency_hz: float, live=None):
    """H(e^{jωT}) = C (e^{jωT} I − A)^{-1} B: the complex gain from ``user``'s drive to the output row C.

    ``output``: (n,) row selecting what is observed (e.g. one site's x_O). A steady sinusoidal
    drive of amplitude a gives a steady output of amplitude a·|H| (the system being stable).
    """
    a = state_matrix(cfg, live)
    z = np.exp(1j * 2.0 * np.pi * float(frequency_hz) / float(cfg["rate_hz"]))
    return complex(output @ np.linalg.solve(z * np.eye(len(a)) - a, input_vector(cfg, user, live)))


def translation_mode(cfg: Mapping[str, Any], live=None) -> np.ndarray:
    """Unit vector (n,) of uniform translation: every position (delay line included) equal, velocities 0."""
    live = _live(cfg, live)
    max_delay = max_delay_steps(cfg, live)
    size, xd, _, xo, _, lagged = layout(len(live), max_delay)
    t = np.zeros(size)
    t[xd] = t[xo] = 1.0
    for lag in range(1, max_delay):
        t[lagged(lag)[0]] = 1.0
    return t / np.linalg.norm(t)


def translation_is_a_mode(cfg: Mapping[str, Any], live=None) -> bool:
    """Uniform translation is an exact eigenvector (eigenvalue 1) iff no live hand has a stiffness K_h > 0."""
    return all(site_params(cfg, i).hand_stiffness == 0.0 for i in _live(cfg, live))


def deflated_eigenvalues(cfg: Mapping[str, Any], live=None) -> np.ndarray:
    """The eigenvalues of A that decide stability, complex: every one but the translation eigenvalue 1.

    Exact deflation (when :func:`translation_is_a_mode`): a Householder reflection H maps the
    translation vector t to e_1; since A t = t, H A H is block upper triangular with 1 in
    the corner, and the rest of the spectrum is that of its trailing (n-1, n-1) block.
    Raises if A t ≠ t then (a model bug). With a hand stiffness the full spectrum, shape (n,).

    A symmetric phase (orchestrator.analysis.modal: equal users, one delay, a mean-coupled
    scheme) takes the same eigenvalues mode by mode, each difference mode's repeated N − 1 times.
    Always a dense solve (of the full matrix or of each mode): the verdicts and ρ may count
    roots instead (:func:`method_detail` says which method a phase takes).
    """
    live = _live(cfg, live)
    pieces = _pieces(cfg, live)
    return np.concatenate([np.tile(_dense_deflated(p), p.mode.multiplicity if p.mode else 1) for p in pieces])


class _Piece(NamedTuple):
    """A block of one phase's spectrum: the whole loop, or one mode of a symmetric phase.

    ``core``, ``width``: its state matrix's layout as a core and a delay line (delayline.split);
    ``deflate``: its deciding eigenvalues by a dense solve; ``free``: its roots at exactly 1 that
    the verdict sets aside (checked by ``check_free`` before they are divided out of a count)."""

    matrix: np.ndarray
    mode: modal.Mode | None
    core: int
    width: int
    free: int
    deflate: Callable[[np.ndarray], np.ndarray]
    check_free: Callable[[np.ndarray], None]


def _pieces(cfg: Mapping[str, Any], live: list[int], sym: modal.Symmetry | None | bool = False) -> list[_Piece]:
    """The blocks of a phase's spectrum: one per mode where it is symmetric, else the whole loop.
    ``sym``: the phase's symmetry where already found (False: find it)."""
    if sym is False:
        sym = modal.symmetry(cfg, live, _phase_delays(cfg, live))
    scheme = schemes.get(cfg["scheme"])
    if isinstance(sym, modal.Symmetry):
        reckon = cfg["network"].get("stale", "hold") == "extrapolate"
        integrator = cfg.get("integrator", "forward_euler")
        translates = translation_is_a_mode(cfg, live)
        t = modal.translation(sym.delay)
        out = []
        for mode in modal.mode_gains(sym.n):
            a = modal.mode_matrix(scheme, sym.site, sym.delay, mode.gain, reckon=reckon, integrator=integrator)
            free = int(mode.common and translates)
            out.append(
                _Piece(
                    a,
                    mode,
                    len(SiteState._fields),
                    len(scheme.message_fields),
                    free,
                    (lambda m, t=t: _translation_deflated(m, t)) if free else np.linalg.eigvals,
                    (lambda m, t=t: _check_translation(m, t)) if free else _nothing,
                )
            )
        return out
    n_states = state_count(cfg, live)
    _check_size(n_states, arrays=_PROBE_ARRAYS)
    a = state_matrix(cfg, live)
    n = len(live)
    free = free_mode_count(cfg, live)
    if getattr(scheme, "stateful", False):
        terms = node_terms(cfg, live)
        width = scheme.linear_fields(terms) * node_channels(scheme, terms, n)[2]
        core = (len(SiteState._fields) + scheme.linear_node(n)) * n + width
        return [_Piece(a, None, core, width, free, lambda m: _free_deflated(cfg, m, live), _nothing)]
    core, width = len(SiteState._fields) * n, len(scheme.message_fields) * n
    if not free:
        return [_Piece(a, None, core, width, 0, np.linalg.eigvals, _nothing)]
    t = translation_mode(cfg, live)
    return [_Piece(a, None, core, width, 1, lambda m: _translation_deflated(m, t), lambda m: _check_translation(m, t))]


def _nothing(_: np.ndarray) -> None:
    return None


def _dense_deflated(piece: _Piece) -> np.ndarray:
    _check_size(len(piece.matrix))
    return piece.deflate(piece.matrix)


# What the choice between a dense solve and a count costs here [s] (measured on this VM: a dense
# solve of 1002 states takes 1.0 s, of 1632 states 1.9 s; a count of a mode of 1002 states 0.02 s,
# of 1632 states with a core of 64 (N = 16, not symmetric) 2.1 s; a spectral radius is about 15
# counts). Both are exact: the model only picks the faster.
_DENSE_S = 0.8e-9  # per state³
_FREE_FACTOR = 1.2  # the Householder deflation's products
_SAMPLE_S = 2.5e-6  # per sample of a count, plus the determinant's
_DET_S = 1e-9  # per core state³ and sample
_RADIUS_COUNTS = 15


def _counts(piece: _Piece, *, radius: bool) -> bool:
    """Whether a count (orchestrator.analysis.delayline) is faster than a dense solve for this piece:
    its verdict (``radius`` False) or its spectral radius."""
    n = len(piece.matrix)
    if n <= piece.core:
        return False  # no delay line: nothing to count on
    samples = 4 * (2 * n - piece.core) + 64
    count_s = samples * (_SAMPLE_S + _DET_S * piece.core**3) * (_RADIUS_COUNTS if radius else 1)
    dense_s = _DENSE_S * n**3 * (_FREE_FACTOR if piece.free else 1.0)
    return count_s < dense_s or n > MAX_STATES


def _line(piece: _Piece) -> delayline.DelayLine:
    piece.check_free(piece.matrix)
    line = delayline.split(piece.matrix, core=piece.core, width=piece.width)
    if piece.free and delayline.nullity_at_one(line) < piece.free:
        raise AssertionError(f"{piece.free} free modes declared, but 1 is not a root that many times")
    return line


def _piece_radius(piece: _Piece) -> tuple[float, str]:
    """(ρ of the piece's deciding roots, how it was taken: "dense" or "counted")."""
    if _counts(piece, radius=True):
        try:
            return delayline.radius(_line(piece), free=piece.free), "counted"
        except delayline.Undecided:
            pass  # a root on a circle it bisects, or ρ < 1/2: the dense solve decides
    eig = _dense_deflated(piece)
    return (float(np.max(np.abs(eig))) if eig.size else 0.0), "dense"


def _piece_stable(piece: _Piece) -> bool:
    """ρ < 1 − MARGINAL_TOL for the piece (a marginal root is not stable), the faster way."""
    if _counts(piece, radius=False):
        try:
            return delayline.outside(_line(piece), 1.0 - MARGINAL_TOL, free=piece.free) == 0
        except delayline.Undecided:
            pass  # a root on the marginal band's edge to rounding: the dense solve decides
    eig = _dense_deflated(piece)
    return (float(np.max(np.abs(eig))) if eig.size else 0.0) < 1.0 - MARGINAL_TOL


def _check_size(n_states: int, arrays: int = 0) -> None:
    """ConfigError if a dense solve (or, with ``arrays``, a matrix of that many n × n arrays) of
    ``n_states`` would need more than DENSE_MEMORY_BYTES, saying how much."""
    arrays = arrays or _DENSE_ARRAYS
    limit = int((DENSE_MEMORY_BYTES / (8 * arrays)) ** 0.5)
    if n_states > limit:
        need = arrays * 8 * n_states**2 / 2**30
        what = "dense eigenvalue solve" if arrays == _DENSE_ARRAYS else "matrix"
        raise ConfigError(
            f"network.delay_ms: the closed loop has {n_states} states (N × delay line): its {what} "
            f"would need {need:.1f} GiB, at most {DENSE_MEMORY_BYTES / 2**30:g} GiB here ({limit} "
            "states); equal users behind one delay take the modes instead, or use --method simulate"
        )


def _check_translation(a: np.ndarray, t: np.ndarray) -> None:
    residual = np.linalg.norm(a @ t - t)
    if residual > _TRANSLATION_TOL:
        raise AssertionError(f"uniform translation is not an eigenvector with eigenvalue 1 (|At - t| = {residual:.3g})")


def _translation_deflated(a: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The eigenvalues of ``a`` but the 1 of its eigenvector ``t`` (unit norm): a Householder
    reflection H maps t to e_1, and H A H is block upper triangular with 1 in the corner."""
    _check_translation(a, t)
    u = t.copy()
    u[0] -= 1.0
    h = np.eye(len(t)) - 2.0 * np.outer(u, u) / (u @ u) if u @ u > 0 else np.eye(len(t))
    return np.linalg.eigvals((h @ a @ h)[1:, 1:])


def _phase_spectrum(cfg: Mapping[str, Any], live: list[int]) -> tuple[float, str, str | None]:
    """(ρ, method_detail, the critical mode) of one phase: ``common`` or ``difference`` where it
    splits into modes (the one whose eigenvalue has the largest modulus), None from the full matrix."""
    sym = modal.symmetry(cfg, live, _phase_delays(cfg, live))
    radii = [(*_piece_radius(p), p) for p in _pieces(cfg, live, sym)]
    rho, _, worst = max(radii, key=lambda r: r[0])
    critical = None if worst.mode is None else ("common" if worst.mode.common else "difference")
    return rho, _method_text(cfg, live, sym, [how for _, how, _ in radii]), critical


def _phase_stable(cfg: Mapping[str, Any], live: list[int]) -> bool:
    """The phase's verdict alone (no ρ): what every boundary search asks, the faster way per piece."""
    return all(_piece_stable(p) for p in _pieces(cfg, live))


def method_detail(cfg: Mapping[str, Any], live=None) -> str:
    """How ρ of the ``live`` sites' phase is taken, in words: by modes (a symmetric phase: how many
    states each) or from the full matrix (its states), each by a dense solve or by counting roots."""
    live = _live(cfg, live)
    sym = modal.symmetry(cfg, live, _phase_delays(cfg, live))
    hows = ["counted" if _counts(p, radius=True) else "dense" for p in _pieces(cfg, live, sym)]
    return _method_text(cfg, live, sym, hows)


def _method_text(cfg: Mapping[str, Any], live: list[int], sym: modal.Symmetry | None, hows: list[str]) -> str:
    how = hows[0] if len(set(hows)) == 1 else "/".join(hows)
    if sym is not None:
        size = modal.mode_size(schemes.get(cfg["scheme"]), sym.delay)
        return f"modal ({how}): 2 modes of {size} states (N = {sym.n} equal users, one delay of {sym.delay} steps)"
    return f"{how}: {state_count(cfg, live)} states"


def node_terms(cfg: Mapping[str, Any], live=None) -> Any:
    """A stateful scheme's terms for the ``live`` nodes of a phase (renumbered in order where the
    scheme says how: ``phase_terms``)."""
    scheme = schemes.get(cfg["scheme"])
    terms = scheme.terms(cfg)
    if hasattr(scheme, "phase_terms"):
        terms = scheme.phase_terms(terms, _live(cfg, live))
    return terms


def state_count(cfg: Mapping[str, Any], live=None) -> int:
    """The states of :func:`state_matrix` for the ``live`` sites, without building it."""
    live = _live(cfg, live)
    n, max_delay = len(live), max_delay_steps(cfg, live)
    scheme = schemes.get(cfg["scheme"])
    if getattr(scheme, "stateful", False):
        terms = node_terms(cfg, live)
        lines, _, channels = node_channels(scheme, terms, n)
        d = _live_delays(cfg, live)
        max_delay = max([1, *(int(d[r, s]) for s, r in lines)])
        per_site = len(SiteState._fields) + scheme.linear_node(n)
        return per_site * n + max_delay * scheme.linear_fields(terms) * channels
    return layout(n, max_delay)[0]


# Eigenvalues this close to 1 are the free modes a scheme declares; after them, moduli this close
# to 1 are "marginal" (on the unit circle to rounding: neither decaying nor growing).
_FREE_TOL = 1e-8
MARGINAL_TOL = 1e-9


def _free_deflated(cfg: Mapping[str, Any], a: np.ndarray, live: list[int]) -> np.ndarray:
    """A stateful scheme's deciding eigenvalues: all but its free modes (``free_modes``: the
    eigenvalues at exactly 1 it leaves, drift and static line forces). Those are semisimple (a
    static state per mode), so their eigenvalues come out at 1 to rounding: the ``expected``
    eigenvalues nearest to 1 are set aside, each checked within _FREE_TOL of it (else the model
    is not what the scheme says: raises). One more at 1 (a parameter that frees one more mode,
    K_T = 0 say) stays: marginal, not stable."""
    expected = free_mode_count(cfg, live)
    eig = np.linalg.eigvals(a)
    if expected == 0:
        return eig
    order = np.argsort(np.abs(eig - 1.0))
    free = eig[order[:expected]]
    if np.max(np.abs(free - 1.0)) > _FREE_TOL:
        raise AssertionError(
            f"scheme {cfg['scheme']!r}: {int(np.sum(np.abs(eig - 1.0) <= _FREE_TOL))} eigenvalues at 1, "
            f"the scheme leaves {expected} free"
        )
    return eig[order[expected:]]


def free_mode_count(cfg: Mapping[str, Any], live=None) -> int:
    """How many modes the stability verdict sets aside as free (eigenvalue exactly 1): uniform
    translation for a mean-coupled scheme without a hand spring, what a stateful scheme declares."""
    live = _live(cfg, live)
    scheme = schemes.get(cfg["scheme"])
    if getattr(scheme, "stateful", False):
        anchored = sum(site_params(cfg, i).hand_stiffness > 0.0 for i in live)
        return int(scheme.free_modes(node_terms(cfg, live), len(live), anchored))
    return 1 if translation_is_a_mode(cfg, live) else 0


def stiffness_key(cfg: Mapping[str, Any]) -> str:
    """The config key of the stiffness that holds the scheme's copies (or its object) together: its
    ``stiffness_key`` (centralized: the device coupler K_VC), else the coordination K_T."""
    return str(getattr(schemes.get(cfg["scheme"]), "stiffness_key", "coordination.stiffness"))


def copy_mass(cfg: Mapping[str, Any], live: Sequence[int], svo_mass: float | None = None) -> float:
    """The mass [kg] each live copy holds: m_O / N_live, or m_O whole where a server holds the one
    object; m_O the config's, or ``svo_mass``."""
    m_o = float(cfg["svo"]["mass_kg"]) if svo_mass is None else float(svo_mass)
    return m_o if getattr(schemes.get(cfg["scheme"]), "servers", 0) else m_o / len(live)


def phases(cfg: Mapping[str, Any]) -> list[Phase]:
    """The config's membership phases (peer.model.membership), over its whole duration."""
    return membership(cfg).phases(n_steps(cfg))


def phase_verdicts(cfg: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per membership phase: its updates and times, the live users, N_live, the copy mass, ρ and the verdict.

    A phase with no live user has no matrix (ρ None, stable). ``start_s`` is the time of the
    phase's first update, (start − 1) / rate_hz.
    """
    rate = float(cfg["rate_hz"])
    out = []
    for ph in phases(cfg):
        rho, detail, critical = _phase_spectrum(cfg, list(ph.live)) if ph.live else (None, None, None)
        marginal = rho is not None and abs(rho - 1.0) <= MARGINAL_TOL
        out.append(
            {
                "start_step": ph.start,
                "end_step": ph.end - 1,
                "start_s": (ph.start - 1) / rate,
                "end_s": (ph.end - 1) / rate,
                "live": list(ph.live),
                "n_live": len(ph.live),
                "copy_mass_kg": copy_mass(cfg, ph.live) if ph.live else None,
                "spectral_radius": rho,
                "stable": rho is None or (rho < 1.0 and not marginal),
                "marginal": marginal,
                "free_modes": free_mode_count(cfg, ph.live) if ph.live else 0,
                "method_detail": detail,
                "critical_mode": critical,
                "coordinated": len(ph.live) >= 2,
            }
        )
    return out


def spectral_radius(cfg: Mapping[str, Any]) -> float:
    """max |λ| over the stability-deciding eigenvalues of A (:func:`deflated_eigenvalues`), in the
    worst membership phase; < 1 iff stable. (One phase, every user, without membership changes.)"""
    radii = [v["spectral_radius"] for v in phase_verdicts(cfg) if v["spectral_radius"] is not None]
    return max(radii) if radii else 0.0


def is_stable(cfg: Mapping[str, Any]) -> bool:
    """Exact verdict: in every membership phase every mode but the free ones (uniform translation;
    a stateful scheme's declared free modes) decays; marginal (ρ within MARGINAL_TOL of 1) counts
    as unstable. The same rule as :func:`phase_verdicts`' ``stable``, without taking ρ."""
    return all(_phase_stable(cfg, list(ph.live)) for ph in phases(cfg) if ph.live)


# ---------------------------------------------------------------- the time-domain check


def diverges(trace, windows: int = 10, against: str = "middle") -> bool:
    """Divergence detector on a Trace (orchestrator.reference.Trace).

    With constant inputs the step-to-step change of the state, e[k] = s[k] - s[k-1], obeys
    the homogeneous dynamics e[k+1] = A e[k] exactly, and so does its change
    e[k] - e[k-1], the second difference of the state. That one is read: a uniform
    translation drops out of the first difference already, and a uniform drift (users'
    forces that do not sum to zero: every body moving at one velocity, e constant along
    the translation mode, eigenvalue 1) drops out of the second. So the run diverges iff
    the envelope of the second difference grows: its maximum over x_O, x_HD in the last of
    ``windows`` equal windows is compared with that over the middle one (the second half,
    where the slowest mode dominates). The unstable mode oscillates at
    the Nyquist frequency (e alternates sign) and near the boundary grows slowly, so the
    run must be long: about 1/|ρ-1| steps resolve ρ. A run that has settled to rounding
    noise, or never moved, is stable; a non-finite state diverges.

    ``against="history"`` compares the last window with the largest envelope of every
    earlier window instead (the initial transient included). Use it for realtime runs:
    there a late message kicks the state at random times, so the homogeneous law above
    does not hold and a kick in the last window would outgrow a settled middle window;
    a real divergence still outgrows the whole history, a decaying kick never does.
    """
    x = np.concatenate([trace.x_copy, trace.x_device], axis=1)
    if not np.all(np.isfinite(x)):
        return True
    change = np.max(np.abs(np.diff(x, n=2, axis=0)), axis=1) if len(x) > 2 else np.zeros(0)  # (n_steps - 1,)
    if len(change) < 4:
        return False  # too short to see growth; finite so far
    windows = min(windows, len(change) // 2)
    size = len(change) // windows
    envelope = change[: size * windows].reshape(windows, size).max(axis=1)
    scale = max(float(np.max(np.abs(x))), 1e-300)
    noise = 64 * np.finfo(float).eps * scale  # settled: changes are rounding noise
    if against not in ("middle", "history"):
        raise ValueError(f"against must be 'middle' or 'history', got {against!r}")
    last = envelope[-1]
    earlier = envelope[windows // 2] if against == "middle" else envelope[:-1].max()
    if last <= noise:
        return False
    return bool(last > earlier)


def excited(cfg: Mapping[str, Any], size_m: float = 1e-4) -> dict:
    """A copy of ``cfg`` whose device start positions are nudged by distinct, asymmetric offsets [m].

    Users with equal parameters and starts compute bit-identical states, so a mode that
    breaks their symmetry is exactly zero forever in the simulation, however unstable (the
    paper's pattern at N = 8 hides the Nyquist mode this way). Offsets of about ``size_m``,
    different for every user (fractional parts of i·φ), excite every mode.
    """
    golden = (1 + math.sqrt(5)) / 2
    users = [
        {**u, "x0_m": float(u["x0_m"]) + size_m * ((i + 1) * golden % 1.0 - 0.5)} for i, u in enumerate(users_of(cfg))
    ]
    return variant(cfg, {"users": users}, validate_result=False)


def constant_inputs(cfg: Mapping[str, Any]) -> dict:
    """A copy of ``cfg`` whose every drive is held at its first update's value (forces and hand
    targets alike): stability does not depend on the input, and with constant inputs the
    step-to-step change obeys the homogeneous dynamics that :func:`diverges` reads."""
    rate = float(cfg["rate_hz"])
    users = []
    for u in users_of(cfg):
        value = drive(u, rate)[0].value(1)
        if u.get("hand") is not None:
            users.append({**u, "hand": {**u["hand"], "target": {"kind": "constant", "position_m": value}}})
        else:
            users.append({**u, "force_n": value, "force": None})
    return variant(cfg, {"users": users}, validate_result=False)


def simulate_stable(cfg: Mapping[str, Any], duration_s: float = 10.0) -> bool:
    """Time-domain verdict: simulate :func:`excited` ``cfg`` for ``duration_s`` [s], apply :func:`diverges`.

    Inputs held constant (:func:`constant_inputs`); with membership changes, each phase's
    live sites are simulated on their own for ``duration_s`` and every one must be stable.
    Resolves |ρ - 1| down to a few times 1/(duration_s · rate_hz).
    """
    from haptic_coop.orchestrator.analysis.reference import simulate  # late: the reference imports nothing from here

    run = variant(excited(constant_inputs(cfg)), {"duration_s": float(duration_s)}, validate_result=False)
    mem = membership(cfg)
    if mem.trivial:
        with np.errstate(over="ignore", invalid="ignore"):
            return not diverges(simulate(run))
    n = len(users_of(cfg))
    for ph in phases(cfg):
        if len(ph.live) < 1:
            continue
        with np.errstate(over="ignore", invalid="ignore"):
            trace = simulate(run, members=constant(n, ph.live))
            if diverges(_columns(trace, list(ph.live))):
                return False
    return True


def _columns(trace, sites: list[int]):
    """The Trace of ``sites`` only (their columns)."""
    from haptic_coop.orchestrator.analysis.reference import Trace

    per_site = {k: v[:, sites] for k, v in trace.arrays().items() if k not in ("t_s", "used_step", "servers")}
    return Trace(t_s=trace.t_s, used_step=trace.used_step[:, sites][:, :, sites], **per_site)


# Link conditions that make a link's delay vary from message to message, or drop messages.
_IRREGULAR = ("jitter_ms", "loss", "gemodel", "loss_state", "duplicate", "corrupt", "reorder", "rate", "slot")


def constant_delays(cfg: Mapping[str, Any]) -> bool:
    """Every link has one constant delay for the whole run (none of :data:`_IRREGULAR`, no
    schedule): the loop is LTI between membership events, and a lockstep trace obeys the
    homogeneous dynamics exactly (so :func:`diverges` may use its sharp test)."""
    n = len(users_of(cfg))
    for i in range(n):
        for j in range(n):
            if i != j:
                segments = link_conditions(cfg["network"], j, i)
                if len(segments) > 1 or any(segments[0][2].get(key) for key in _IRREGULAR):
                    return False
    return True


def window_against(cfg: Mapping[str, Any], *, lockstep: bool) -> str:
    """What :func:`diverges` compares the last window with for a trace of ``cfg``: "middle" (the sharp
    test) where the trace obeys the homogeneous dynamics exactly, a lockstep run or a simulation
    with constant delays; else "history": realtime is kicked by late messages, and jitter or loss
    kick any trace (an older neighbour state, a wave lost to zero), at any step."""
    return "middle" if lockstep and constant_delays(cfg) else "history"


# A tail shorter than this many steps is no basis for a verdict from the trace.
MIN_QUIET_STEPS = 20


def quiet_from(cfg: Mapping[str, Any], drops: Mapping[tuple[int, int], int] | None = None) -> int | None:
    """The first update from which every drive is constant and nobody joins or leaves (None: a drive
    varies to the end, a sine or a chirp). From there the trace obeys the homogeneous dynamics."""
    rate = float(cfg["rate_hz"])
    starts = [1]
    for u in users_of(cfg):
        settles = drive(u, rate)[0].settles_at
        if settles is None:
            return None
        starts.append(settles)
    mem = membership(cfg, drops)
    events = [c for c in [*mem.changes(), *mem.drops.values()] if c <= n_steps(cfg)]
    if events:  # a joiner is coupled once its first state arrives: a link delay later
        starts.append(max(events) + max_delay_steps(cfg))
    return max(starts)


def trace_verdict(cfg: Mapping[str, Any], trace, against: str = "middle", drops=None) -> tuple[bool, str]:
    """(stable, basis) of a run's or a simulation's own trace.

    :func:`diverges` needs constant inputs and a fixed set of sites, so it reads the trace
    from :func:`quiet_from` on, over the sites live in its last row. Where the inputs vary to
    the end, or the quiet tail is shorter than MIN_QUIET_STEPS, the verdict is the exact one
    (:func:`is_stable` over the membership phases) and ``basis`` says so.
    """
    start = quiet_from(cfg, drops)
    rows = trace.x_copy.shape[0]
    if start is None or rows - start < MIN_QUIET_STEPS:
        why = "a drive varies to the end" if start is None else "the inputs settle too late"
        return is_stable(cfg), f"eigenvalues ({why})"
    sites = [i for i in range(trace.n_users) if trace.live[-1, i]]
    if not sites:
        return True, "no user live at the end"
    tail = _columns(trace, sites)
    tail = type(tail)(**{k: v[start - 1 :] for k, v in tail.arrays().items()})
    basis = "trace" if start == 1 else f"trace from update {start} (inputs constant from there)"
    return not diverges(tail, against=against), basis


# ---------------------------------------------------------------- boundaries


def _value(cfg: Mapping[str, Any], vary: str) -> float:
    section, key = vary.split(".")
    return float(cfg[section][key])


@dataclass(frozen=True)
class Boundary:
    """Stability boundary along one parameter.

    value: the boundary (kg for svo.mass_kg, N/m for coordination.stiffness); the last
        stable value found, within ``resolution`` (relative) of the unstable one; None if
        no crossing was found within [floor, ceiling] (``note`` says which way).
    stable_side: "above" (mass) or "below" (stiffness).
    bracket: (stable, unstable) values bounding the crossing.
    evaluations: number of stability verdicts computed.
    """

    vary: str
    method: str
    value: float | None
    stable_side: str
    bracket: tuple[float, float] | None
    resolution: float
    evaluations: int
    note: str = ""


_LIMITS = {"svo.mass_kg": (1e-9, 1e6), "coordination.stiffness": (1e-6, 1e12), "coupling.stiffness": (1e-6, 1e12)}


def _verdict(method: str, duration_s: float | None) -> Callable[[Mapping[str, Any]], bool]:
    if method == "eigen":
        return is_stable
    if method == "simulate":
        return lambda c: simulate_stable(c, duration_s or 10.0)
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def boundary(
    cfg: Mapping[str, Any],
    vary: str,
    method: str = "eigen",
    resolution: float | None = None,
    duration_s: float | None = None,
    on_verdict: Callable[[float, bool], None] | None = None,
) -> Boundary:
    """The stability boundary along ``vary`` (:data:`VARIABLES`: "svo.mass_kg", "coordination.stiffness"
    or "coupling.stiffness").

    Stability need not be monotone in the parameter, so the crossing is first bracketed
    by geometric steps (×2) from the config's value toward the unstable side (or, if the
    config point is unstable, toward the stable side), then bisected geometrically until
    the bracket is narrower than ``resolution`` relative (default 1e-6 for eigen, 1e-3 for
    simulate). The crossing found is the one nearest the config value along that path.
    ``duration_s``: simulated time per verdict for method="simulate" (default 10 s).
    ``on_verdict(value, stable)``: called after every verdict (progress).
    """
    if vary not in VARIABLES:
        raise ValueError(f"vary must be one of {VARIABLES}, got {vary!r}")
    stable_at = _verdict(method, duration_s)
    resolution = resolution or (1e-6 if method == "eigen" else 1e-3)
    side = STABLE_SIDE[vary]
    floor, ceiling = _LIMITS[vary]
    # Moving "toward unstable" means down for mass, up for stiffness.
    toward_unstable = 0.5 if side == "above" else 2.0
    evaluations = 0

    def stable(v: float) -> bool:
        nonlocal evaluations
        evaluations += 1
        verdict = stable_at(variant(cfg, {vary: float(v)}, validate_result=False))
        if on_verdict is not None:
            on_verdict(v, verdict)
        return verdict

    v = min(max(_value(cfg, vary), floor), ceiling)
    here = stable(v)
    step = toward_unstable if here else 1.0 / toward_unstable
    if method == "eigen":
        last = v  # the scan's last value in range: where it would stop, had no verdict turned
        while floor <= last * step <= ceiling:
            last *= step
        found = _crossing_bracket(cfg, vary, v, step > 1.0, here, stable, resolution, last)
        if isinstance(found, tuple):
            good, bad = found
            return Boundary(vary, method, good, side, (good, bad), resolution, evaluations)
        if found is not None:
            return Boundary(
                vary, method, None, side, None, resolution, evaluations, _whole_range(here, last, cfg, vary)
            )
    while True:
        nxt = v * step
        if not floor <= nxt <= ceiling:
            return Boundary(vary, method, None, side, None, resolution, evaluations, _whole_range(here, v, cfg, vary))
        if stable(nxt) != here:
            break
        v = nxt
    good, bad = (v, nxt) if here else (nxt, v)
    good, bad = bisect_geometric(good, bad, stable, resolution)
    return Boundary(vary, method, good, side, (good, bad), resolution, evaluations)


# Each boundary parameter as the u in which det H is affine (one row depends on it): a stiffness
# itself, a mass as u = 1/m (its row is scaled by T/m). True: the reciprocal. Where det H turns out
# not to be affine in u (delayline.crossings checks), the search bisects on verdicts alone.
_AFFINE_IN_RECIPROCAL = {"svo.mass_kg": True, "coordination.stiffness": False, "coupling.stiffness": False}


def _crossing_bracket(
    cfg: Mapping[str, Any],
    vary: str,
    v: float,
    upward: bool,
    here: bool,
    stable: Callable[[float], bool],
    resolution: float,
    last: float,
) -> tuple[float, float] | float | None:
    """(good, bad) within ``resolution`` around the nearest parameter value past ``v`` (``upward``
    or down) where the verdict turns from ``here``, by D-subdivision: each piece's count of roots
    outside the circle at ``v`` and the crossings past it (delayline.crossings, every phase and
    piece) say the verdict between any two crossings; the verdicts on both sides of the one found
    confirm it. ``last`` (the scan's last value in range) where no crossing turns the verdict
    before it, confirmed by its verdict there. None where this cannot be had (det H not affine in the
    parameter, a piece without a delay line layout, a confirmation that fails): the scan and
    bisection decide."""
    reciprocal = _AFFINE_IN_RECIPROCAL[vary]
    values = (v, v * 1.5, v / 1.5)
    us3 = tuple(1.0 / x if reciprocal else x for x in values)
    events: list[tuple[float, int, int]] = []  # (parameter, piece, change of its count outside)
    counts: list[int] = []
    for ph in phases(cfg):
        if not ph.live:
            continue
        live = list(ph.live)
        sets = [_pieces(variant(cfg, {vary: float(x)}, validate_result=False), live) for x in values]
        for trio in zip(*sets, strict=True):
            try:
                lines = tuple(_line(piece) for piece in trio)
                counts.append(delayline.outside(lines[0], 1.0 - MARGINAL_TOL, free=trio[0].free))
            except (AssertionError, delayline.Undecided):
                return None
            # on the verdict's own circle: at long delays a root takes a while across the marginal band
            found = delayline.crossings(lines, us3, free=trio[0].free, r=1.0 - MARGINAL_TOL)  # type: ignore[arg-type]
            if found is None:
                return None
            us, changes = found
            index = len(counts) - 1
            for u, change in zip(us, changes, strict=True):
                if u > 0:  # a change per growing u; a mass grows as u = 1/m falls
                    events.append((float(1.0 / u if reciprocal else u), index, int(-change if reciprocal else change)))
    if (all(c == 0 for c in counts)) != here:
        return None  # the count and the verdict disagree at v (a root in the marginal band)
    ahead = sorted(
        (e for e in events if (e[0] > v if upward else e[0] < v) and min(v, last) <= e[0] <= max(v, last)),
        key=lambda e: e[0],
        reverse=not upward,
    )
    for p, index, change in ahead:
        counts[index] += change if upward else -change
        if (all(c == 0 for c in counts)) == here:
            continue
        f = 1.0 + resolution / 2.5
        near, far = (p / f, p * f) if upward else (p * f, p / f)
        if stable(far) == here or stable(near) != here:
            return None
        return (near, far) if here else (far, near)
    return last if stable(last) == here else None


def _whole_range(here: bool, last: float, cfg: Mapping[str, Any], vary: str) -> str:
    scanned = f"[{min(last, _value(cfg, vary)):g}, {max(last, _value(cfg, vary)):g}]"
    return f"{'stable' if here else 'unstable'} over the whole scanned range {scanned}"


@dataclass(frozen=True)
class GridResult:
    """The paper's style of search: step the parameter on a grid until the loop goes unstable.

    value: the last stable grid value (smallest stable mass, largest stable stiffness).
    first_unstable: the grid value after it.
    """

    vary: str
    value: float
    first_unstable: float
    step: float
    evaluations: int


def grid_search(
    cfg: Mapping[str, Any],
    vary: str,
    step: float,
    method: str = "eigen",
    start: float | None = None,
    max_steps: int = 1_000_000,
) -> GridResult:
    """Scan ``vary`` on a grid of ``step`` from ``start`` (default: the config value).

    Mass is decreased, stiffness increased, as in the paper's Section III, until the first
    unstable grid point; the last stable one is the result. If the start is unstable the
    scan goes the other way to the first stable point. Values are rounded to the grid's
    decimals so 0.142 is 0.142.
    """
    if vary not in VARIABLES:
        raise ValueError(f"vary must be one of {VARIABLES}, got {vary!r}")
    stable_at = _verdict(method, None)
    decimals = max(0, -int(math.floor(math.log10(step))) + 3)
    direction = -1.0 if STABLE_SIDE[vary] == "above" else 1.0
    value = _value(cfg, vary) if start is None else float(start)
    count = 1
    if not stable_at(variant(cfg, {vary: value}, validate_result=False)):
        # Start on the unstable side: walk back toward stability; the first stable grid
        # point is then the answer the paper's downward (upward) scan would have found.
        for count in range(2, max_steps + 2):
            nxt = round(value - direction * step, decimals)
            if nxt <= 0:
                break
            if stable_at(variant(cfg, {vary: nxt}, validate_result=False)):
                return GridResult(vary, nxt, value, step, count)
            value = nxt
        raise ConfigError(f"{vary}: no stable grid point within {max_steps} steps of {step} from the config value")
    for count in range(2, max_steps + 2):
        nxt = round(value + direction * step, decimals)
        if nxt <= 0 or not stable_at(variant(cfg, {vary: nxt}, validate_result=False)):
            return GridResult(vary, value, nxt, step, count)
        value = nxt
    raise ConfigError(f"{vary}: no unstable grid point within {max_steps} steps of {step}")


__all__ = [
    "Boundary",
    "GridResult",
    "METHODS",
    "STABLE_SIDE",
    "UNITS",
    "VARIABLES",
    "boundary",
    "constant_inputs",
    "deflated_eigenvalues",
    "diverges",
    "excited",
    "frequency_response",
    "grid_search",
    "input_vector",
    "is_stable",
    "link_delay_steps",
    "max_delay_steps",
    "phase_verdicts",
    "phases",
    "quiet_from",
    "simulate_stable",
    "spectral_radius",
    "state_matrix",
    "trace_verdict",
    "translation_is_a_mode",
    "translation_mode",
    "window_against",
]
