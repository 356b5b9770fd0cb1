"""tc-netem's random machinery in numpy: distribution tables, tabledist, correlated uniforms.

Everything here reproduces the semantics of Linux ``net/sched/sch_netem.c`` and of the
iproute2 table generators (``netem/normal.c``, ``pareto.c``, ``paretonormal.c``):

* A random draw is a u32 (the kernel's ``prandom_u32``). Here it comes from a counter-based
  stream (see :mod:`network.shim`), so message m always sees draw m.
* Correlation is the kernel's ``get_crandom``: with ρ' = rho_u32 + 1,
  ``last = (value·(2^32 − ρ') + last·ρ') >> 32``, an integer AR(1) average of the fresh
  draw and the previous output. Like netem's, it is *not* variance-preserving: a
  correlated uniform is squeezed toward the middle, so a correlated jitter has a smaller
  spread and a correlated small loss percentage gives fewer losses than configured.
  That is what ``tc`` does; we keep it rather than "fix" it.
* ``tabledist(mu, sigma, rnd, dist)``: uniform (no table) spreads over [mu − σ, mu + σ);
  with a table, ``mu + σ · table[rnd % size] / NETEM_DIST_SCALE`` (the kernel's integer
  rounding is done in float here, a difference far below one step).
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
DISTRIBUTIONS = ("uniform", "normal", "pareto", "paretonormal")

_TABLESIZE = 16384  # the generators' resolution; every 4th entry is emitted → 4096
_PARETO_A = 3.0


def percent_to_u32(percent) -> np.ndarray:
    """tc's get_percent: ``rint(percent/100 · UINT32_MAX)``, as int64 (elementwise)."""
    return np.rint(np.asarray(percent, dtype=float) / 100.0 * UINT32_MAX).astype(np.int64)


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


def crandom(rnd: np.ndarray, rho_percent, last0: int) -> np.ndarray:
    """The kernel's get_crandom over a sequence of fresh u32 draws.

    rnd:          (n,) uint64/int64 holding u32 values, the fresh draws in message order
    rho_percent:  scalar or (n,) correlation in percent (per message, so a schedule may change it)
    last0:        u32, the state before message 0 (the kernel seeds it with a random u32)
    returns       (n,) int64 u32 values. Where ρ = 0 the fresh draw is returned and, as in the
                  kernel, the state is left untouched.

    The recursion is sequential by nature (each output feeds the next), so it runs as a
    Python loop over plain ints — only over the messages whose correlation is non-zero.
    """
    rnd = np.asarray(rnd, dtype=np.int64)
    n = rnd.shape[0]
    rho = np.broadcast_to(percent_to_u32(rho_percent), (n,))
    if not rho.any():
        return rnd.copy()
    out = rnd.copy()
    vals = rnd.tolist()
    rhos = rho.tolist()
    res = out.tolist()
    last = int(last0)
    two32 = 1 << 32
    for m in range(n):
        r = rhos[m]
        if r == 0:
            continue
        r1 = r + 1
        last = (vals[m] * (two32 - r1) + last * r1) >> 32
        res[m] = last
    return np.asarray(res, dtype=np.int64)


def distribution_code(name: str) -> int:
    """Index of a jitter distribution name in :data:`DISTRIBUTIONS` (codes travel in int8 arrays)."""
    try:
        return DISTRIBUTIONS.index(name)
    except ValueError:
        raise ValueError(f"jitter_distribution must be one of {DISTRIBUTIONS}, got {name!r}") from None


def tabledist(mu_ms, sigma_ms, rnd: np.ndarray, distribution) -> np.ndarray:
    """netem's tabledist on arrays: the delay [ms] of each message from its u32 draw ``rnd``.

    mu_ms, sigma_ms: scalars or (n,) [ms]; distribution: a name, or (n,) int codes
    (:func:`distribution_code`). Where σ = 0 the result is exactly mu. Values may be
    negative (the caller clips).
    """
    rnd = np.asarray(rnd, dtype=np.int64)
    n = rnd.shape[0]
    mu = np.broadcast_to(np.asarray(mu_ms, dtype=float), (n,))
    sigma = np.broadcast_to(np.asarray(sigma_ms, dtype=float), (n,))
    if isinstance(distribution, str):
        distribution = distribution_code(distribution)
    code = np.broadcast_to(np.asarray(distribution, dtype=np.int64), (n,))
    # uniform: (rnd % 2σ) − σ + mu, i.e. mu + σ·(2u − 1) with u = rnd / 2^32 in [0, 1)
    unit = rnd / 2.0**31 - 1.0
    for c, name in enumerate(DISTRIBUTIONS[1:], start=1):
        sel = code == c
        if sel.any():
            unit = np.where(sel, dist_table(name)[rnd % 4096] / NETEM_DIST_SCALE, unit)
    return np.where(sigma == 0, mu, mu + sigma * unit)
