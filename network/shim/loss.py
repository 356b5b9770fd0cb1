"""netem's loss models on arrays: ``loss random P C``, ``loss gemodel p r 1-h 1-k``, ``loss state p13 …``.

Each model is the kernel's per-packet function (sch_netem.c ``loss_event``, ``loss_gilb_ell``,
``loss_4state``) written elementwise, in u32 units (tc's get_percent), plus the two ways
the shim runs a model over a link's messages:

* a Markov model (Gilbert–Elliott, 4-state) is a finite-state chain. Per message, the
  packets it sends through the model (the original, and its clone when the duplicate
  draw made one and the original survived) map the state before the message to the state
  after it; that map is a small table (one entry per state), the tables compose, and a
  prefix composition (:func:`chain_states`) gives the state before every message at
  once. Same draws, same decisions as stepping the chain packet by packet.
* random loss with correlation is get_crandom's recursion, sequential by nature
  (:func:`random_loss`), a plain loop only when the correlation is non-zero.

Kernel details kept: random loss draws nothing when P = 0 (``q->loss && …``), so its
correlation state does not move then; Gilbert–Elliott decides the loss from the state
*before* the transition (GOOD: u2 < 1−k; BAD: u2 > h, h = UINT32_MAX − (1−h) as tc
stores it), and starts GOOD; the 4-state model starts in TX_IN_GAP_PERIOD, adds its
thresholds as u32 (a1 + a4, a2 + a3 wrap like the C), and a packet is lost iff the chain
moves to a lost state.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Callable

import numpy as np

from haptic_coop.network.shim.netem import crandom

GOOD, BAD = 0, 1  # the kernel's GOOD_STATE, BAD_STATE
TX_GAP, TX_BURST, LOST_BURST, LOST_GAP = 0, 1, 2, 3  # TX_IN_GAP_PERIOD … LOST_IN_GAP_PERIOD
GE_START, GI_START = GOOD, TX_GAP
_U32 = 0xFFFFFFFF


def ge_step(state, u1, u2, p, r, h, k1):
    """loss_gilb_ell, elementwise: (next state, lost). u1 steps the chain, u2 decides the loss."""
    bad = state == BAD
    lost = np.where(bad, u2 > h, u2 < k1)
    nxt = np.where(bad, np.where(u1 < r, GOOD, BAD), np.where(u1 < p, BAD, GOOD))
    return nxt, lost


def gi_step(state, u, a1, a2, a3, a4, a5):
    """loss_4state, elementwise: (next state, lost). a1..a5 = p13, p31, p32, p14, p23 (the kernel's clg order)."""
    s14 = (a1 + a4) & _U32
    s23 = (a2 + a3) & _U32
    nxt = np.select(
        [state == TX_GAP, state == TX_BURST, state == LOST_BURST],
        [
            np.where(u < a4, LOST_GAP, np.where(u < s14, LOST_BURST, TX_GAP)),
            np.where(u < a5, LOST_BURST, TX_BURST),
            np.where(u < a3, TX_BURST, np.where(u < s23, TX_GAP, LOST_BURST)),
        ],
        TX_GAP,  # LOST_IN_GAP_PERIOD always returns to TX_IN_GAP_PERIOD
    )
    return nxt, (nxt == LOST_BURST) | (nxt == LOST_GAP)


@lru_cache(maxsize=None)
def _maps(n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Every map of {0 … S-1} to itself as a code (Σ f(s)·S^s): (maps[code, s] = f(s), compose[g, f] = code of g∘f)."""
    count = n_states**n_states
    powers = n_states ** np.arange(n_states)
    maps = (np.arange(count)[:, None] // powers) % n_states
    compose = (maps[:, maps] * powers).sum(axis=2).astype(np.uint16)  # [g, f, s] = g(f(s))
    return maps, compose


def _prefix(codes: np.ndarray, compose: np.ndarray) -> np.ndarray:
    """Inclusive prefix composition out[m] = codes[m] ∘ … ∘ codes[0], pairing up level by level (~2n lookups)."""
    n = codes.shape[0]
    if n == 1:
        return codes.copy()
    pairs = compose[codes[1::2], codes[0 : n - n % 2 : 2]]
    up = _prefix(pairs, compose)
    out = np.empty_like(codes)
    out[0] = codes[0]
    out[1::2] = up
    out[2::2] = compose[codes[2::2], up[: (n - 1) // 2]]
    return out


def chain_states(table: np.ndarray, s0: int) -> np.ndarray:
    """State before each message of a chain whose message m maps state s to ``table[m, s]``.

    table: (n, S) integer next-state maps, S <= 4. Returns (n,) int64. The maps are coded as
    integers and composed by a lookup table, pairwise (a work-efficient prefix scan).
    """
    n, n_states = table.shape
    before = np.empty(n, dtype=np.int64)
    if n == 0:
        return before
    maps, compose = _maps(n_states)
    codes = (table * (n_states ** np.arange(n_states))).sum(axis=1).astype(np.uint16)
    before[0] = s0
    before[1:] = maps[_prefix(codes, compose)[:-1], s0]
    return before


def chain_with_clones(
    step: Callable, n_states: int, s0: int, active: np.ndarray, dup: np.ndarray, orig_args: tuple, clone_args: tuple
) -> tuple[np.ndarray, np.ndarray]:
    """A Markov loss model over a link: (lost_orig, lost_clone), both (n,) bool.

    step(state, *args) -> (next, lost) is the model's kernel function; orig_args / clone_args
    its per-message draws and parameters for the original and the clone. On messages where
    ``active`` is False the model is not in use (the state is held, nothing is lost). The
    clone passes the model right after its original, iff ``dup`` and the original survived
    (netem_enqueue: count = 1 + dup − lost > 1).
    """
    n = active.shape[0]
    clones = bool(dup.any())
    table = np.empty((n, n_states), dtype=np.int64)
    lost_o = np.empty((n, n_states), dtype=bool)
    lost_c = np.zeros((n, n_states), dtype=bool)
    for s in range(n_states):
        s1, lo = step(np.full(n, s), *orig_args)
        if clones:
            s2, lc = step(s1, *clone_args)
            s1 = np.where(dup & ~lo, s2, s1)
            lost_c[:, s] = lc
        table[:, s] = np.where(active, s1, s)
        lost_o[:, s] = lo
    state = chain_states(table, s0)
    rows = np.arange(n)
    return active & lost_o[rows, state], active & lost_c[rows, state]


def random_loss(
    u_orig: np.ndarray, u_clone: np.ndarray | None, thr: np.ndarray, rho: np.ndarray, dup: np.ndarray, last0: int
) -> tuple[np.ndarray, np.ndarray]:
    """netem ``loss random``: (lost_orig, lost_clone), (n,) bool; lost iff thr != 0 and thr >= get_crandom.

    thr, rho: (n,) u32 loss probability and correlation (thr = 0 where this model is not in use:
    then nothing is drawn). u_clone: None when no message is duplicated (lost_clone is then all
    False). Uncorrelated, every packet's decision is its own draw's; with a correlation the
    clone's call sits between its original's and the next message's.
    """
    lost_o = (thr != 0) & (thr >= u_orig)
    if u_clone is None:
        u_clone = np.zeros_like(u_orig)
        lost_c = np.zeros(u_orig.shape[0], dtype=bool)
    else:
        lost_c = (thr != 0) & (thr >= u_clone)
    if not rho.any() or not ((thr != 0) & (rho != 0)).any():
        return lost_o, lost_c
    if not dup.any():  # no clone to interleave: get_crandom over the calls (thr != 0) alone
        c = crandom(u_orig, np.where(thr != 0, rho, 0), last0)
        return (thr != 0) & (thr >= c), lost_c
    last = int(last0)
    two32 = 1 << 32
    uo, uc, th, rh, dp = u_orig.tolist(), u_clone.tolist(), thr.tolist(), rho.tolist(), dup.tolist()
    lo_l, lc_l = lost_o.tolist(), lost_c.tolist()
    for m in np.flatnonzero(thr != 0).tolist():
        r, t = rh[m], th[m]
        c = uo[m]
        if r:  # get_crandom, inline (this loop is the hot one of a correlated loss)
            c = last = (c * (two32 - r - 1) + last * (r + 1)) >> 32
        lo = lo_l[m] = t >= c
        if dp[m] and not lo:
            c = uc[m]
            if r:
                c = last = (c * (two32 - r - 1) + last * (r + 1)) >> 32
            lc_l[m] = t >= c
    return np.array(lo_l, dtype=bool), np.array(lc_l, dtype=bool)
