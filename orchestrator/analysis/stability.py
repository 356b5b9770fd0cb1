"""Exact stability of the closed loop, and the time-domain check of it.

With a constant delay the N sites form one linear time-invariant discrete-time system
s[k+1] = A s[k] + u (u: the users' constant pushes, irrelevant to stability). Its state
per site is (x_HD, ẋ_HD, x_O, ẋ_O), followed by a delay line holding the copy states of
the last D-1 steps, D the longest link delay in steps (network.shim.delay_steps). The
update producing state k+1 uses a neighbour's copy state of step k+1-d (d = 1: step k).

Uniform translation of every position is an equilibrium direction (no coupler feels it),
so A always has the eigenvalue 1 with eigenvector "all positions 1, all velocities 0";
it is deflated exactly before the spectral radius is taken.

Public API:
    state_matrix(cfg) -> (n, n) array
    translation_mode(cfg) -> (n,) array
    spectral_radius(cfg) -> float
    is_stable(cfg) -> bool
    diverges(trace) -> bool, simulate_stable(cfg) -> bool
    boundary(cfg, vary, method, resolution) -> Boundary
    grid_search(cfg, vary, step) -> GridResult

``cfg`` is always a resolved config dict (orchestrator.config.resolved); nothing here
mutates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from network.shim.schedule import delay_steps, link_conditions
from orchestrator.analysis.bisection import bisect_geometric
from orchestrator.config import ConfigError
from orchestrator.config.variant import variant
from peer.model.params import site_params, users_of

VARIABLES = ("svo.mass_kg", "coordination.stiffness")
METHODS = ("eigen", "simulate")
# Which side of the boundary is stable: a lighter SVO copy or a stiffer coordination
# coupler both raise the loop gain T·K/m until the Nyquist mode leaves the unit circle.
STABLE_SIDE = {"svo.mass_kg": "above", "coordination.stiffness": "below"}
_TRANSLATION_TOL = 1e-9
# A dense eigenvalue solve is O(n³): 2000 states take about a second.
MAX_STATES = 2000


# ---------------------------------------------------------------- the state matrix


def link_delay_steps(cfg: Mapping[str, Any]) -> np.ndarray:
    """(N, N) int array, [i, j] = delay of link j→i in steps; diagonal 0.

    Nominal: the link's conditions at t = 0 (network defaults refined by ``network.links``,
    as the shim resolves them), jitter and loss ignored.
    """
    n = len(users_of(cfg))
    delay_ms = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j:
                delay_ms[i, j] = float(link_conditions(cfg["network"], j, i)[0][2]["delay_ms"])
    d = delay_steps(delay_ms, float(cfg["rate_hz"]))
    np.fill_diagonal(d, 0)
    return d


def _layout(n_users: int, max_delay: int):
    """Index arrays of the state vector blocks: x_HD, ẋ_HD, x_O, ẋ_O, then (x_O, ẋ_O) lag 1 … D-1."""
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


def state_matrix(cfg: Mapping[str, Any]) -> np.ndarray:
    """The discrete-time state matrix A of the whole closed loop, shape (n, n), n = 4N + 2N(D-1).

    Row blocks (each N long, site order): x_HD [m], ẋ_HD [m/s], x_O [m], ẋ_O [m/s], then for
    lag l = 1 … D-1 the copy position and velocity of step k-l. Per-user device and
    coupling overrides, both schemes (through the coordination gain in SiteParams), both
    integrators (config key ``integrator``) and per-link delays (``network.links``) are
    honoured. Jitter, loss and schedules are not LTI and are ignored (nominal delays).
    """
    n = len(users_of(cfg))
    sites = [site_params(cfg, i) for i in range(n)]
    d = link_delay_steps(cfg)
    size, xd, vd, xo, vo, lagged = _layout(n, int(d.max()))
    integrator = cfg.get("integrator", "forward_euler")

    # Each force / acceleration is a linear form of the state: one row vector per site.
    f_vc = np.zeros((n, size))  # F_VC [N]
    f_t = np.zeros((n, size))  # F_T  [N]
    for i, p in enumerate(sites):
        f_vc[i, xd[i]] += p.coupling_stiffness
        f_vc[i, xo[i]] -= p.coupling_stiffness
        f_vc[i, vd[i]] += p.coupling_damping
        f_vc[i, vo[i]] -= p.coupling_damping
        f_t[i, xo[i]] += p.coordination_stiffness
        f_t[i, vo[i]] += p.coordination_damping
        for j in range(n):
            if j != i:
                # x_Od is the mean of the N-1 received copies, each d_ij - 1 steps older than step k.
                lag_x, lag_v = lagged(int(d[i, j]) - 1)
                f_t[i, lag_x[j]] -= p.coordination_stiffness / (n - 1)
                f_t[i, lag_v[j]] -= p.coordination_damping / (n - 1)

    eye = np.eye(size)
    a = np.zeros((size, size))
    for i, p in enumerate(sites):
        a_device = (-f_vc[i] - p.device_damping * eye[vd[i]]) / p.device_mass
        a_copy = (f_vc[i] - f_t[i] - p.svo_damping * eye[vo[i]]) / p.copy_mass
        a[vd[i]] = eye[vd[i]] + p.timestep * a_device
        a[vo[i]] = eye[vo[i]] + p.timestep * a_copy
        if integrator == "semi_implicit_euler":
            a[xd[i]] = eye[xd[i]] + p.timestep * a[vd[i]]
            a[xo[i]] = eye[xo[i]] + p.timestep * a[vo[i]]
        else:
            a[xd[i]] = eye[xd[i]] + p.timestep * eye[vd[i]]
            a[xo[i]] = eye[xo[i]] + p.timestep * eye[vo[i]]
    for lag in range(1, int(d.max())):
        src_x, src_v = lagged(lag - 1)
        dst_x, dst_v = lagged(lag)
        a[dst_x, src_x] = 1.0
        a[dst_v, src_v] = 1.0
    return a


def translation_mode(cfg: Mapping[str, Any]) -> np.ndarray:
    """Unit vector (n,) of uniform translation: every position (delay line included) equal, velocities 0."""
    max_delay = int(link_delay_steps(cfg).max())
    size, xd, _, xo, _, lagged = _layout(len(users_of(cfg)), max_delay)
    t = np.zeros(size)
    t[xd] = t[xo] = 1.0
    for lag in range(1, max_delay):
        t[lagged(lag)[0]] = 1.0
    return t / np.linalg.norm(t)


def deflated_eigenvalues(cfg: Mapping[str, Any]) -> np.ndarray:
    """Eigenvalues of A with the translation eigenvalue 1 removed, shape (n-1,), complex.

    Exact deflation: a Householder reflection H maps the translation vector t to e_1;
    since A t = t, H A H is block upper triangular with 1 in the corner, and the rest of
    the spectrum is that of its trailing (n-1, n-1) block. Raises if A t ≠ t (a model bug).
    """
    n_states = _layout(len(users_of(cfg)), int(link_delay_steps(cfg).max()))[0]
    if n_states > MAX_STATES:
        raise ConfigError(
            f"network.delay_ms: {n_states} states (N × delay line) is too many for the eigenvalue "
            f"analysis (at most {MAX_STATES}); use --method simulate"
        )
    a = state_matrix(cfg)
    t = translation_mode(cfg)
    residual = np.linalg.norm(a @ t - t)
    if residual > _TRANSLATION_TOL:
        raise AssertionError(f"uniform translation is not an eigenvector with eigenvalue 1 (|At - t| = {residual:.3g})")
    u = t.copy()
    u[0] -= 1.0
    h = np.eye(len(t)) - 2.0 * np.outer(u, u) / (u @ u) if u @ u > 0 else np.eye(len(t))
    return np.linalg.eigvals((h @ a @ h)[1:, 1:])


def spectral_radius(cfg: Mapping[str, Any]) -> float:
    """max |λ| over the eigenvalues of A other than the translation mode; < 1 iff stable."""
    return float(np.max(np.abs(deflated_eigenvalues(cfg))))


def is_stable(cfg: Mapping[str, Any]) -> bool:
    """Exact verdict: every mode but uniform translation decays (marginal counts as unstable)."""
    return spectral_radius(cfg) < 1.0


# ---------------------------------------------------------------- the time-domain check


def diverges(trace, windows: int = 10, against: str = "middle") -> bool:
    """Divergence detector on a Trace (orchestrator.reference.Trace).

    With constant inputs the step-to-step change of the state, e[k] = s[k] - s[k-1], obeys
    the homogeneous dynamics e[k+1] = A e[k] exactly, and the translation mode drops out
    of it. So the run diverges iff the envelope of |e| grows: the maximum of |Δx_O|, |Δx_HD|
    over the last of ``windows`` equal windows is compared with that over the middle one
    (the second half, where the slowest mode dominates). The unstable mode oscillates at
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
    change = np.max(np.abs(np.diff(x, axis=0)), axis=1)  # (n_steps,)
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


def simulate_stable(cfg: Mapping[str, Any], duration_s: float = 10.0) -> bool:
    """Time-domain verdict: simulate :func:`excited` ``cfg`` for ``duration_s`` [s], apply :func:`diverges`.

    Resolves |ρ - 1| down to a few times 1/(duration_s · rate_hz).
    """
    from orchestrator.analysis.reference import simulate  # late: the reference imports nothing from here

    run = variant(excited(cfg), {"duration_s": float(duration_s)}, validate_result=False)
    with np.errstate(over="ignore", invalid="ignore"):
        return not diverges(simulate(run))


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


_LIMITS = {"svo.mass_kg": (1e-9, 1e6), "coordination.stiffness": (1e-6, 1e12)}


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
    """The stability boundary along ``vary`` ("svo.mass_kg" or "coordination.stiffness").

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
    while True:
        nxt = v * step
        if not floor <= nxt <= ceiling:
            scanned = f"[{min(v, _value(cfg, vary)):g}, {max(v, _value(cfg, vary)):g}]"
            note = f"{'stable' if here else 'unstable'} over the whole scanned range {scanned}"
            return Boundary(vary, method, None, side, None, resolution, evaluations, note)
        if stable(nxt) != here:
            break
        v = nxt
    good, bad = (v, nxt) if here else (nxt, v)
    good, bad = bisect_geometric(good, bad, stable, resolution)
    return Boundary(vary, method, good, side, (good, bad), resolution, evaluations)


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
    "VARIABLES",
    "boundary",
    "deflated_eigenvalues",
    "diverges",
    "excited",
    "grid_search",
    "is_stable",
    "link_delay_steps",
    "simulate_stable",
    "spectral_radius",
    "state_matrix",
    "translation_mode",
]
