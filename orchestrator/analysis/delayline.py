"""The roots of a closed loop with delay lines, counted on a circle: a stability verdict and a
spectral radius in O(n) evaluations of a small determinant instead of an O(n³) eigenvalue solve.

Every state matrix this tool builds (orchestrator.analysis.linear, .modal) is a core of q states
followed by a shift register: B blocks of w states, block 0 the core's message C s(k) of the
last step, block b that of b + 1 steps ago. The core's next state is A s(k) plus, per lag l, G_l
times the message of l steps ago (G_l: the core rows' columns of block l − 1). With L_l = G_l C,
the Schur complement over the shift gives the characteristic polynomial exactly:

    P(z) = det(zI_n − A_full) = z^(wB) · det H(z),   H(z) = zI_q − A − Σ_l z^(−l) L_l   (q × q)

so the number of roots inside a circle |z| = r is wB plus the winding number of det H around
it (the argument principle; the z^(wB) factor winds wB times on any such circle). The winding is
read from det H sampled on the upper half circle (A real: det H(z̄) is its conjugate, so the half
circle winds half as much), each sample a q × q determinant, with the samples refined wherever
the phase between two of them turns by more than a quarter turn or the modulus has a local
minimum (a root close to the circle). A system's declared free roots at exactly 1 (uniform
translation) are divided out, (z − 1)^free, so they count neither way.

The verdict is :func:`outside` at r = 1 − tolerance (a root in the marginal band counts as
outside, as the dense verdict counts it); the spectral radius :func:`radius` bisects r on the
same count. Both agree with the dense eigenvalues of the full matrix (tests/test_delayline.py:
the verdict on every case, ρ to 1e-9). :func:`cost` says which is cheaper, this or the dense
solve, for a given size.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["DelayLine", "Undecided", "crossings", "nullity_at_one", "outside", "radius", "split"]

# A phase step between two samples above this is refined: a quarter turn cannot hide a whole one.
_MAX_STEP = np.pi / 4
# A sample interval narrower than this (rad) that still needs refining passes through a root.
_FINEST = 1e-14
_REFINE_ROUNDS = 80
# A count that needs more samples than this many times its first ones is given up (Undecided).
_SAMPLE_BUDGET = 16
# A local minimum of log |det H| whose second difference exceeds this is a V (a root nearer the
# circle than the samples are apart), not a resolved parabola: its neighbourhood is refined.
_MAX_DIP = 0.5
# Points evaluated per chunk (memory: chunk · q² complex).
_CHUNK_BYTES = 64 << 20


class Undecided(ArithmeticError):
    """The count is not defined or not reliable here: the circle passes through a root to rounding,
    or the samples it would take exceed the budget (many roots crowding a small circle). The
    caller takes the dense solve instead."""


class DelayLine(NamedTuple):
    """A state matrix (n, n) as its core and delay line (module docstring).

    core: A (q, q); lags: per lag l ≥ 1 with a nonzero term, (l, L_l (q, q)); size: n;
    line_states: w·B, the shift register's states.
    """

    core: np.ndarray
    lags: tuple[tuple[int, np.ndarray], ...]
    size: int
    line_states: int


def split(a: np.ndarray, *, core: int, width: int) -> DelayLine:
    """``a`` (n, n) as a DelayLine: its first ``core`` states the core, then blocks of ``width``.

    Raises AssertionError if ``a`` is not so structured (block 0 reading anything but the core,
    a later block anything but its predecessor): the caller's layout is wrong."""
    n = len(a)
    blocks, rest = divmod(n - core, width) if width else (0, n - core)
    if rest or core <= 0:
        raise AssertionError(f"{n} states are not a core of {core} and blocks of {width}")
    c = a[core : core + width, :core]
    if blocks and np.count_nonzero(a[core : core + width, core:]):
        raise AssertionError("the delay line's first block reads more than the core")
    for b in range(1, blocks):
        rows = a[core + b * width : core + (b + 1) * width]
        prev = slice(core + (b - 1) * width, core + b * width)
        if np.count_nonzero(rows[:, :core]) or np.count_nonzero(rows[:, core + b * width :]):
            raise AssertionError(f"delay line block {b} reads more than block {b - 1}")
        if not np.array_equal(rows[:, prev], np.eye(width)) or np.count_nonzero(rows[:, core : prev.start]):
            raise AssertionError(f"delay line block {b} is not a copy of block {b - 1}")
    lags = []
    for b in range(blocks):
        g = a[:core, core + b * width : core + (b + 1) * width]
        if np.count_nonzero(g):
            lags.append((b + 1, g @ c))
    return DelayLine(np.array(a[:core, :core]), tuple(lags), n, blocks * width)


def nullity_at_one(line: DelayLine, tol: float = 1e-8) -> int:
    """How many independent eigenvectors the full matrix has at exactly 1: the nullity of H(1)
    (q × q; the shift register is invertible at z = 1), singular values below ``tol`` relative."""
    h = np.eye(len(line.core)) - line.core - sum((t for _, t in line.lags), np.zeros_like(line.core))
    s = np.linalg.svd(h, compute_uv=False)
    return int(np.sum(s <= tol * max(1.0, float(s[0]) if s.size else 1.0)))


def _samples(line: DelayLine) -> int:
    # The winding of det H is at most the states plus the delay line's, over the whole circle.
    return 4 * (line.size + line.line_states) + 64


def _evaluate(line: DelayLine, r: float, theta: np.ndarray, free: int) -> tuple[np.ndarray, np.ndarray]:
    """(phase, log modulus) of det H / (z − 1)^free at z = r e^{iθ}: unit complex numbers (0 where
    it vanishes or overflows), and log |·| up to a constant on the circle.

    Inside the unit circle z^(−l) grows: there H is scaled by z^(l_max) (det scaled by
    z^(q·l_max), whose winding :func:`_inside` takes back)."""
    q = len(line.core)
    z = r * np.exp(1j * theta)
    lmax = _max_lag(line)
    scaled = r < 1.0 and lmax > 0
    phase = np.empty(len(z), dtype=complex)
    modulus = np.empty(len(z))
    chunk = max(1, _CHUNK_BYTES // (16 * q * q))
    eye = np.eye(q)
    for s in range(0, len(z), chunk):
        zz = z[s : s + chunk, None, None]
        if scaled:
            h = zz ** (lmax + 1) * eye - zz**lmax * line.core
            for lag, term in line.lags:
                h = h - zz ** (lmax - lag) * term
        else:
            h = zz * eye - line.core
            for lag, term in line.lags:
                h = h - zz ** (-lag) * term
        sign, logdet = np.linalg.slogdet(h)
        ok = np.isfinite(logdet) & (sign != 0)
        phase[s : s + chunk] = np.where(ok, sign, 0.0)
        modulus[s : s + chunk] = np.where(ok, logdet, -np.inf)
    if free:
        d = z - 1.0
        with np.errstate(invalid="ignore", divide="ignore"):
            phase = phase * (np.conj(d) / np.abs(d)) ** free
            modulus = modulus - free * np.log(np.abs(d))
        phase[~np.isfinite(phase)] = 0.0
    return phase, modulus


def _max_lag(line: DelayLine) -> int:
    return max((lag for lag, _ in line.lags), default=0)


def _unresolved_dips(modulus: np.ndarray) -> np.ndarray:
    """The samples at a local minimum of the modulus sharper than the sampling resolves (a root
    nearer the circle than the samples are apart: log|f| dips like a V, not a parabola). At the
    ends the mirror image (conjugate symmetry) is the missing neighbour."""
    padded = np.concatenate([modulus[1:2], modulus, modulus[-2:-1]])
    left, mid, right = padded[:-2], padded[1:-1], padded[2:]
    return np.nonzero((mid < left) & (mid <= right) & (left + right - 2 * mid > _MAX_DIP))[0]


def _winding(line: DelayLine, r: float, free: int) -> int | None:
    """The winding number of det H / (z − 1)^free around |z| = r, or None where the circle passes
    through a root to rounding (no count is defined there) or the samples exceed the budget."""
    theta = np.linspace(0.0, np.pi, _samples(line))
    budget = _SAMPLE_BUDGET * len(theta)
    u, m = _evaluate(line, r, theta, free)
    for _ in range(_REFINE_ROUNDS):
        if not np.all(u != 0):
            return None
        bad = np.abs(np.angle(u[1:] / u[:-1])) > _MAX_STEP
        dips = _unresolved_dips(m)
        bad[dips[dips > 0] - 1] = True
        bad[dips[dips < len(u) - 1]] = True
        if not bad.any():
            break
        if (np.diff(theta)[bad] < _FINEST).any() or len(theta) > budget:
            return None
        at = np.nonzero(bad)[0]
        mid = 0.5 * (theta[at] + theta[at + 1])
        new_u, new_m = _evaluate(line, r, mid, free)
        theta = np.insert(theta, at + 1, mid)
        u, m = np.insert(u, at + 1, new_u), np.insert(m, at + 1, new_m)
    else:
        return None
    total = float(np.sum(np.angle(u[1:] / u[:-1]))) / np.pi
    k = round(total)
    return int(k) if abs(total - k) < 1e-6 else None


def _inside(line: DelayLine, r: float, free: int) -> int | None:
    """How many roots of P but the free ones lie inside |z| < r (None: a root on the circle)."""
    w = _winding(line, r, free)
    if w is None:
        return None
    lmax = _max_lag(line)
    if r < 1.0 and lmax > 0:
        w -= len(line.core) * lmax
    return line.line_states + w


def outside(line: DelayLine, r: float, *, free: int = 0) -> int:
    """How many roots of P, the ``free`` ones at 1 set aside, lie on or outside |z| = r. Raises
    Undecided where the count is not reliable (a root on the circle to rounding, among them)."""
    inside = _inside(line, r, free)
    deciding = line.size - free
    if inside is None:
        raise Undecided(f"no reliable count of the roots on |z| = {r:.15g}")
    if not 0 <= inside <= deciding:
        raise AssertionError(f"{inside} roots counted inside |z| = {r}, of {deciding}: the count is wrong")
    return deciding - inside


def radius(line: DelayLine, *, free: int = 0, rtol: float = 1e-13) -> float:
    """The spectral radius of the deciding roots (all but the ``free`` ones at 1): r bisected on
    :func:`outside` to 1e-5, then the root itself polished by Newton's method on det H from where
    the modulus dips, accepted only where counts just inside and just outside its modulus confirm
    it (else bisection on to ``rtol``). Raises Undecided where ρ is below 1/2: counts on small
    circles crowded with roots near 0 are ill-conditioned, and there a dense solve is the tool."""
    if line.size - free <= 0:
        return 0.0
    edge = 1.0 - 1e-9
    if outside(line, edge, free=free) == 0:
        hi = edge
        for lo in (0.999 * edge, 0.99 * edge, 0.9 * edge, 0.7 * edge, 0.5 * edge):
            if outside(line, lo, free=free) > 0:
                break
            hi = lo
        else:
            raise Undecided("the spectral radius is below 1/2")
    else:
        lo = edge
        # A root z with |z| ≥ 1 is an eigenvalue of A + Σ z^(−l) L_l: no larger than their row sums.
        norm = np.abs(line.core).sum(axis=1).max() + sum(np.abs(t).sum(axis=1).max() for _, t in line.lags)
        bound = 1.0 + float(norm)
        for hi in (1.001, 1.01, 1.1, 2.0, bound):
            if hi >= bound or outside(line, hi, free=free) == 0:
                break
            lo = hi
        hi = min(hi, bound)
    polished = False
    while hi - lo > rtol * hi:
        if not polished and hi - lo < _POLISH_FROM * hi:
            polished = True
            rho = _polish(line, lo, hi, free)
            if rho is not None:
                return rho
        mid = 0.5 * (lo + hi)
        try:
            clear = outside(line, mid, free=free) == 0
        except Undecided:
            if hi - lo <= 1e-9 * hi:
                return float(mid)  # a root on this circle to rounding: ρ is its radius
            mid = lo + 0.382 * (hi - lo)  # elsewhere in the bracket: a root may sit on that circle
            clear = outside(line, mid, free=free) == 0
        if clear:
            hi = mid
        else:
            lo = mid
    return float(hi)


_POLISH_FROM = 1e-5  # the bracket's relative width from which Newton's method takes over
_NEWTON_STEPS = 40


def _det(line: DelayLine, z: np.ndarray) -> np.ndarray:
    zz = z[:, None, None]
    h = zz * np.eye(len(line.core)) - line.core
    for lag, term in line.lags:
        h = h - zz ** (-lag) * term
    return np.linalg.det(h)


def _polish(line: DelayLine, lo: float, hi: float, free: int) -> float | None:
    """The modulus of the outermost deciding root, known to lie in lo ≤ |z| ≤ hi: Newton's method on
    det H from the deepest dips of its modulus on |z| = hi, each result kept if it lands in the
    annulus (not on the free root at 1); the largest is ρ if a count just outside it finds no
    deciding root and one just inside finds one. None where that does not hold."""
    theta = np.linspace(0.0, np.pi, _samples(line))
    _, modulus = _evaluate(line, hi, theta, 0)
    inner = np.arange(1, len(theta) - 1)
    dips = inner[(modulus[inner] < modulus[inner - 1]) & (modulus[inner] <= modulus[inner + 1])]
    ends = [i for i in (0, len(theta) - 1) if modulus[i] < modulus[1 if i == 0 else -2]]
    starts = np.concatenate([dips, np.array(ends, dtype=int)])
    starts = starts[np.argsort(modulus[starts])][:8]
    z = hi * np.exp(1j * theta[starts])
    with np.errstate(all="ignore"):
        for _ in range(_NEWTON_STEPS):
            h = 1e-7 * np.abs(z)
            f = _det(line, z)
            slope = (_det(line, z + h) - _det(line, z - h)) / (2 * h)
            step = np.where(slope != 0, f / slope, 0.0)
            z = z - step
            if np.all(np.abs(step) <= 1e-15 * np.abs(z)):
                break
    moduli = np.abs(z)
    keep = np.isfinite(moduli) & (moduli >= lo * (1 - 1e-12)) & (moduli <= hi * (1 + 1e-12))
    if free:
        keep &= np.abs(z - 1.0) > 1e-7
    if not keep.any():
        return None
    rho = float(moduli[keep].max())
    try:
        if outside(line, rho * (1 + 1e-11), free=free) == 0 and outside(line, rho * (1 - 1e-11), free=free) > 0:
            return rho
    except Undecided:
        return None
    return None


# The relative misfit of a third line's determinant below which det H counts as affine in u.
_AFFINE_TOL = 1e-7
_CROSSING_ROUNDS = 60


def _det_ratio(a: DelayLine, b: DelayLine, theta: np.ndarray, r: float) -> np.ndarray:
    """det H_b / det H_a at z = r e^{iθ} (complex; nan where det H_a vanishes)."""
    pa, ma = _evaluate(a, r, theta, 0)
    pb, mb = _evaluate(b, r, theta, 0)
    with np.errstate(invalid="ignore", over="ignore"):
        return np.where(pa != 0, pb / np.where(pa != 0, pa, 1.0) * np.exp(mb - ma), np.nan)


def crossings(
    lines: tuple[DelayLine, DelayLine, DelayLine], us: tuple[float, float, float], *, free: int = 0, r: float = 1.0
) -> tuple[np.ndarray, np.ndarray] | None:
    """Where roots cross the circle |z| = ``r`` as u varies, for a system whose det H is affine in u (one
    row depends on it: a stiffness, or 1/m of a mass): (u (k,) ascending, change (k,) int: how many
    roots leave the circle as u grows past each, +2/−2 for a conjugate pair, ±1 at z = ±1), or None
    where det H is not affine in u (the third line disagrees).

    ``lines``: the system at the three values ``us`` (the first two define the line, the third
    checks it). With D(θ, u) = det H(e^{iθ}; u) affine in u, the root on the circle at e^{iθ} is
    at u(θ) = u_a − (u_b − u_a) / (D_b/D_a − 1), real where D_b/D_a is: the sign changes of
    Im(D_b/D_a) along the half circle, bisected, and its ends (z = ±1; z = 1 left out where the
    ``free`` roots sit there, for every u). The count outside the circle at one u and these
    changes give it at every u (D-subdivision); the caller confirms a boundary with verdicts on
    both sides of it."""
    a, b, c = lines
    ua, ub, uc = us
    lo = 1e-9 if free and r == 1.0 else 0.0
    theta = np.linspace(lo, np.pi, _samples(a))
    ratio = _det_ratio(a, b, theta, r)
    check = _det_ratio(a, c, theta, r)
    predicted = 1.0 + (uc - ua) / (ub - ua) * (ratio - 1.0)
    ok = np.isfinite(ratio) & np.isfinite(check)
    if not ok.any() or np.any(np.abs(check[ok] - predicted[ok]) > _AFFINE_TOL * (1.0 + np.abs(predicted[ok]))):
        return None
    # Refine where the ratio's phase turns fast, so no sign change of its imaginary part hides.
    for _ in range(_REFINE_ROUNDS):
        step = np.abs(np.angle(ratio[1:] / ratio[:-1]))
        bad = ~(step <= _MAX_STEP)
        if not bad.any() or len(theta) > _SAMPLE_BUDGET * _samples(a):
            break
        at = np.nonzero(bad & (np.diff(theta) > _FINEST))[0]
        if not at.size:
            break
        mid = 0.5 * (theta[at] + theta[at + 1])
        theta = np.insert(theta, at + 1, mid)
        ratio = np.insert(ratio, at + 1, _det_ratio(a, b, mid, r))
    im = np.sign(ratio.imag)
    inner = np.arange(1, len(theta) - 2)  # sign changes between inner samples; the ends are real
    at = inner[(im[inner] * im[inner + 1] < 0) & np.isfinite(ratio[inner]) & np.isfinite(ratio[inner + 1])]
    left, right = theta[at], theta[at + 1]
    sign_left = im[at]
    for _ in range(_CROSSING_ROUNDS):
        mid = 0.5 * (left + right)
        s = np.sign(_det_ratio(a, b, mid, r).imag)
        same = s == sign_left
        left, right = np.where(same, mid, left), np.where(same, right, mid)
    ends = np.array([np.pi] if free and r == 1.0 else [0.0, np.pi])
    theta_star = np.concatenate([0.5 * (left + right), ends])
    multiplicity = np.concatenate([np.full(len(left), 2), np.ones(len(ends), dtype=int)])
    at_circle = _det_ratio(a, b, theta_star, r)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = ua - (ub - ua) / (at_circle.real - 1.0)
        # Which way the root moves as u grows: outward iff Im((R − 1) / ((u − u_a) R'(θ))) > 0, with
        # R = D_b/D_a (implicit differentiation of D_a·(1 + (u − u_a)/(u_b − u_a)·(R − 1)) = 0).
        h = 1e-7
        slope = (_det_ratio(a, b, theta_star + h, r) - _det_ratio(a, b, theta_star - h, r)) / (2 * h)
        radial = np.imag((at_circle - 1.0) / ((u - ua) * slope))
    keep = np.isfinite(u) & np.isfinite(radial) & (radial != 0)
    order = np.argsort(u[keep])
    return u[keep][order], (np.sign(radial[keep]) * multiplicity[keep])[order].astype(int)
