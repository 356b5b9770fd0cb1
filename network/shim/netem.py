"""tc-netem's arithmetic in numpy: distribution tables, tabledist, get_crandom, packet_time_ns.

Every function here follows Linux ``net/sched/sch_netem.c`` (6.12 and 6.18 read the same)
and iproute2's ``tc/q_netem.c`` and table generators (``netem/normal.c``, ``pareto.c``,
``paretonormal.c``) in the kernel's own units: probabilities and correlations as u32
(``tc``'s ``get_percent``: rint(percent/100 · UINT32_MAX)), times as integer ns, sizes in
bytes, rates in bytes/s. Draws are u32 values held in int64 arrays (the kernel's
``prandom_u32_state``); where they come from is :mod:`network.shim.schedule`'s business.

* ``get_crandom``: with ρ' = ρ + 1, ``last = (value·(2^32 − ρ') + last·ρ') >> 32``, an
  integer average of the fresh draw and the previous output; ρ = 0 returns the fresh draw
  and leaves ``last`` alone. Not variance-preserving: the output is squeezed toward 2^31.
* ``tabledist``: σ = 0 gives μ with no draw at all (so the correlation state does not move).
  Without a table (uniform) ``((rnd % 2σ) + μ) − σ``: the *low* bits of the correlated u32
  decide, and the low bits of get_crandom's output are nearly independent from one packet
  to the next, so ``delay 100ms 10ms 50%`` keeps the full spread (std σ/√3) and almost no
  autocorrelation. With a table, ``table[rnd % 4096]`` (again the low bits) is scaled by σ
  in the kernel's split integer arithmetic (exact to the ns, rounding included).
* ``packet_time_ns``: length + packet_overhead, rounded up to whole cells of
  cell_size + cell_overhead if cell_size is set, times 1e9 / rate, integer division.
* The tables are generated the way iproute2 generates them, in numpy, instead of being
  shipped: 4096 signed 16-bit entries each, scaled by NETEM_DIST_SCALE = 8192.
  normal: the inverse normal CDF; pareto: shape a = 3, shifted to mean 0 and scaled by 4/3
  (clipped at 32767, i.e. 4σ); paretonormal: (normal + 3·pareto)/4, entry by entry.
"""

from __future__ import annotations

from functools import lru_cache
from math import erf, sqrt

import numpy as np

NETEM_DIST_SCALE = 8192
UINT32_MAX = 0xFFFFFFFF
INT_MAX = 0x7FFFFFFF  # the kernel caps jitter (s32 in tabledist) here: netem_change, get_slot
DISTRIBUTIONS = ("uniform", "normal", "pareto", "paretonormal")
TABLE_DISTRIBUTIONS = DISTRIBUTIONS[1:]  # the ones with a table; uniform is the kernel's no-table case
# How tabledist reads the correlated u32: "netem" by its low bits (rnd % 2σ, rnd % size), as the
# kernel does; "high_bits", not netem's, by its high bits ((rnd·2σ) >> 32, (rnd·size) >> 32), so
# successive delays really are correlated (and their spread narrows as get_crandom's average does).
JITTER_CORRELATION_MODES = ("netem", "high_bits")
NSEC_PER_SEC = 1_000_000_000

_TABLESIZE = 16384  # the generators' resolution; every 4th entry is emitted → 4096
_PARETO_A = 3.0


def _normal_inverse_table() -> np.ndarray:
    """normal.c's table[i] = the last x on a 0.00005 grid in [-10, 10.05) with rint(16384·Φ(x)) == i."""
    x = -10.0 + 0.00005 * np.arange(int(round(20.05 / 0.00005)))
    phi = 0.5 + 0.5 * np.vectorize(erf)(x / sqrt(2.0))
    idx = np.rint(_TABLESIZE * phi).astype(np.int64)
    table = np.zeros(_TABLESIZE + 1)
    table[idx] = x  # fancy assignment keeps the last write per index, as the C loop does
    return table


def _pareto_values(i: np.ndarray) -> np.ndarray:
    """pareto.c / paretonormal.c's value for u = i/65536: (u^(-1/a) − 1.5)·(4/3)·8192, capped at 32767."""
    d = 1.0 / np.power(i / 65536.0, 1.0 / _PARETO_A)
    d = (d - 1.5) * (4.0 / 3.0) * NETEM_DIST_SCALE
    return np.rint(np.minimum(d, 32767.0))


@lru_cache(maxsize=None)
def dist_table(name: str) -> np.ndarray:
    """The netem distribution table ``name`` (normal, pareto, paretonormal): (4096,) int64, scale 8192."""
    if name == "normal":
        vals = np.rint(_normal_inverse_table()[0:_TABLESIZE:4] * NETEM_DIST_SCALE)
    elif name == "pareto":
        vals = _pareto_values(np.arange(65536, 0, -16, dtype=float))
    elif name == "paretonormal":
        i = np.arange(0, _TABLESIZE, 4)
        norm = np.rint(_normal_inverse_table()[i] * NETEM_DIST_SCALE)
        par = _pareto_values((65536 - 4 * i).astype(float))
        vals = np.trunc((norm + 3 * par) / 4)  # C integer division truncates toward zero
    else:
        raise ValueError(f"no netem table for distribution {name!r}; one of {DISTRIBUTIONS[1:]}")
    out = np.clip(vals, -32768, 32767).astype(np.int64)
    out.setflags(write=False)
    return out


def table_moments(name: str) -> tuple[float, float]:
    """Mean and standard deviation of ``table/8192`` (what netem's definition gives in units of σ)."""
    if name == "uniform":
        return 0.0, 1.0 / sqrt(3.0)
    t = dist_table(name) / NETEM_DIST_SCALE
    return float(t.mean()), float(t.std())


def percent_to_u32(percent) -> np.ndarray:
    """tc's get_percent: ``rint(percent/100 · UINT32_MAX)``, as int64 (elementwise)."""
    return np.rint(np.asarray(percent, dtype=float) / 100.0 * UINT32_MAX).astype(np.int64)


def complement_to_u32(percent) -> np.ndarray:
    """tc's ``set_percent(&x, 1. - p)`` for a default derived from p: ``rint((1 − p/100) · UINT32_MAX)``.

    Not always equal to percent_to_u32(100 − p) to the last unit, hence its own function."""
    return np.rint((1.0 - np.asarray(percent, dtype=float) / 100.0) * UINT32_MAX).astype(np.int64)


def ms_to_ns(ms) -> np.ndarray:
    """A time in ms as the kernel's integer ns (rint), elementwise int64."""
    return np.rint(np.asarray(ms, dtype=float) * 1e6).astype(np.int64)


def crandom(rnd: np.ndarray, rho_u32, last0: int) -> np.ndarray:
    """The kernel's get_crandom over a sequence of fresh u32 draws, one per call.

    rnd:     (n,) int64 holding u32 values: the fresh draws, in call order
    rho_u32: scalar or (n,) the correlation of each call (u32); 0 returns the fresh draw and
             leaves the state alone, which is also how a caller marks calls that do not happen
    last0:   u32, the state before the first call (the kernel seeds it at random: init_crandom)
    returns  (n,) int64 u32 values

    The recursion is sequential by nature (each output feeds the next), so it runs as a
    Python loop over plain ints, over the calls whose correlation is non-zero only.
    """
    rnd = np.asarray(rnd, dtype=np.int64)
    n = rnd.shape[0]
    rho = np.broadcast_to(np.asarray(rho_u32, dtype=np.int64), (n,))
    idx = np.flatnonzero(rho)
    if idx.size == 0:
        return rnd.copy()
    vals = rnd[idx].tolist()
    r1s = (rho[idx] + 1).tolist()
    res = []
    last = int(last0)
    two32 = 1 << 32
    for v, r1 in zip(vals, r1s, strict=True):
        last = (v * (two32 - r1) + last * r1) >> 32
        res.append(last)
    out = rnd.copy()
    out[idx] = res
    return out


def crandom1(value: int, rho: int, last: int) -> tuple[int, int]:
    """One get_crandom call on plain ints: (answer, new last). ρ = 0: (value, last)."""
    if rho == 0:
        return value, last
    r1 = rho + 1
    answer = (value * ((1 << 32) - r1) + last * r1) >> 32
    return answer, answer


def distribution_code(name: str) -> int:
    """Index of a jitter distribution name in :data:`DISTRIBUTIONS` (codes travel in int8 arrays)."""
    try:
        return DISTRIBUTIONS.index(name)
    except ValueError:
        raise ValueError(f"jitter_distribution must be one of {DISTRIBUTIONS}, got {name!r}") from None


def _trunc_div(x: np.ndarray, d: int) -> np.ndarray:
    """C's s64 division (toward zero), elementwise."""
    q = np.abs(x) // d
    return np.where(x < 0, -q, q)


def tabledist(mu_ns, sigma_ns, rnd: np.ndarray, dist, high_bits=False) -> np.ndarray:
    """The kernel's tabledist on arrays: (n,) int64 ns, from μ, σ [ns] and the (correlated) u32 ``rnd``.

    mu_ns, sigma_ns: scalars or (n,) int64 [ns], σ in 0 … INT_MAX; dist: a name or (n,) codes
    (:func:`distribution_code`). Where σ = 0 the result is μ (the kernel draws nothing then).
    high_bits: scalar or (n,) bool, read rnd by its high bits instead (not netem's, see
    :data:`JITTER_CORRELATION_MODES`). Results may be negative: the kernel sends such a packet at once.
    """
    rnd = np.asarray(rnd, dtype=np.int64)
    n = rnd.shape[0]
    mu = np.broadcast_to(np.asarray(mu_ns, dtype=np.int64), (n,))
    sigma = np.broadcast_to(np.asarray(sigma_ns, dtype=np.int64), (n,))
    if isinstance(dist, str):
        dist = distribution_code(dist)
    code = np.broadcast_to(np.asarray(dist, dtype=np.int64), (n,))
    high = np.broadcast_to(np.asarray(high_bits, dtype=bool), (n,))
    if not code.any() and sigma.all() and not high.any():  # uniform everywhere: no masks
        return ((rnd % (2 * sigma)) + mu) - sigma
    out = mu.copy()
    drawn = sigma != 0
    sel = drawn & (code == 0)
    if sel.any():
        s, r = sigma[sel], rnd[sel]
        scaled = ((r.astype(np.uint64) * (2 * s).astype(np.uint64)) >> np.uint64(32)).astype(np.int64)  # < 2^64
        out[sel] = (np.where(high[sel], scaled, r % (2 * s)) + mu[sel]) - s
    for c, name in enumerate(TABLE_DISTRIBUTIONS, start=1):
        sel = drawn & (code == c)
        if sel.any():
            r = rnd[sel]
            t = dist_table(name)[np.where(high[sel], (r * 4096) >> 32, r % 4096)]
            s = sigma[sel]
            x = (s % NETEM_DIST_SCALE) * t
            x = x + np.where(x >= 0, NETEM_DIST_SCALE // 2, -(NETEM_DIST_SCALE // 2))
            out[sel] = _trunc_div(x, NETEM_DIST_SCALE) + (s // NETEM_DIST_SCALE) * t + mu[sel]
    return out


def tabledist1(mu: int, sigma: int, rnd: int, code: int, high_bits: bool = False) -> int:
    """:func:`tabledist` for one packet, on plain ints (the queue simulation's inner loop)."""
    if sigma == 0:
        return mu
    if code == 0:
        return (((rnd * 2 * sigma) >> 32 if high_bits else rnd % (2 * sigma)) + mu) - sigma
    t = _table_list(DISTRIBUTIONS[code])[(rnd * 4096) >> 32 if high_bits else rnd % 4096]
    x = (sigma % NETEM_DIST_SCALE) * t
    x += NETEM_DIST_SCALE // 2 if x >= 0 else -(NETEM_DIST_SCALE // 2)
    q = abs(x) // NETEM_DIST_SCALE
    return (-q if x < 0 else q) + (sigma // NETEM_DIST_SCALE) * t + mu


@lru_cache(maxsize=None)
def _table_list(name: str) -> list[int]:
    return dist_table(name).tolist()


def packet_time_ns(length, rate_bytes_s, packet_overhead=0, cell_size=0, cell_overhead=0) -> np.ndarray:
    """The kernel's packet_time_ns: serialisation time [ns] of packets of ``length`` bytes, elementwise.

    length + packet_overhead bytes; with a cell size, rounded up to whole cells and each cell
    counted as cell_size + cell_overhead bytes; then len · 1e9 / rate (bytes/s), integer
    division. rate must be > 0 where the result is used (0 gives 0 here: no rate).
    """
    length = np.asarray(length, dtype=np.int64) + np.asarray(packet_overhead, dtype=np.int64)
    cell = np.asarray(cell_size, dtype=np.int64)
    rate = np.asarray(rate_bytes_s, dtype=np.int64)
    safe_cell = np.where(cell > 0, cell, 1)
    cells = length // safe_cell
    cells = cells + (length > cells * safe_cell)
    length = np.where(cell > 0, cells * (cell + np.asarray(cell_overhead, dtype=np.int64)), length)
    return np.where(rate > 0, length * NSEC_PER_SEC // np.where(rate > 0, rate, 1), 0)
