"""Loss models of netem: ``loss random P [correlation C]`` and ``loss gemodel p r 1-h 1-k``.

Pure functions of per-message u32 draws and per-message parameters (arrays of shape (n,)),
so a schedule may change the parameters from one message to the next.

Gilbert–Elliott, as the kernel's ``loss_gilb_ell``: a two-state chain, GOOD at start.
For message m in state s_m: lost with probability 1−k (GOOD) or 1−h (BAD); then the
chain moves GOOD→BAD with probability p, BAD→GOOD with probability r. The kernel steps
it with one draw per packet in a loop; here the chain is computed for all messages at
once from one transition draw per message (same law, different use of the draws):

  from either state, draw u: go GOOD if u < r·2^32; go BAD if u ≥ (1−p)·2^32.

When p + r ≤ 1 the two events are disjoint and every message either *sets* the next state
or *holds* it, so the state is the last set value (a running maximum of indices). When
p + r > 1 both can hold at once, which means "flip"; the parity of the flips since the
last set is added. Stationary BAD probability p/(p+r); mean BAD sojourn 1/r messages.
"""

from __future__ import annotations

import numpy as np

from network.shim.netem import UINT32_MAX, crandom, percent_to_u32

_TWO32 = 1 << 32


def below(u: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """u32 draws ``u`` under u32 thresholds ``thr`` (probability thr/2^32), elementwise bool.

    100 % (UINT32_MAX) would still miss u = 2^32−1, so it is made certain explicitly, like
    netem's "~0 => all"; 0 % never hits.
    """
    return (u < thr) | (thr >= UINT32_MAX)


def random_loss(rnd: np.ndarray, loss_percent, correlation_percent, last0: int) -> np.ndarray:
    """netem ``loss random``: lost iff loss_u32 != 0 and loss_u32 >= crandom(rnd). (n,) bool."""
    rnd = np.asarray(rnd, dtype=np.int64)
    thr = np.broadcast_to(percent_to_u32(loss_percent), rnd.shape)
    c = crandom(rnd, correlation_percent, last0)
    return (thr > 0) & (thr >= c)


def gilbert_elliott_states(rnd_transition: np.ndarray, p_percent, r_percent) -> np.ndarray:
    """State of the chain *at* each message (before its transition): (n,) bool, True = BAD."""
    u = np.asarray(rnd_transition, dtype=np.int64)
    n = u.shape[0]
    p = np.broadcast_to(percent_to_u32(p_percent), (n,))
    r = np.broadcast_to(percent_to_u32(r_percent), (n,))
    go_good = u < r
    go_bad = u >= _TWO32 - p
    set_good = go_good & ~go_bad
    set_bad = go_bad & ~go_good
    flip = go_good & go_bad
    # next_state[m] = state after message m's transition.
    idx = np.arange(n)
    last_set = np.maximum.accumulate(np.where(set_good | set_bad, idx, -1))
    base = np.where(last_set >= 0, set_bad[np.maximum(last_set, 0)], False)
    cflip = np.cumsum(flip)
    flips_since: np.ndarray = cflip - np.where(last_set >= 0, cflip[np.maximum(last_set, 0)], 0)
    next_state = base ^ (flips_since % 2 == 1)
    state = np.empty(n, dtype=bool)
    if n:
        state[0] = False  # the kernel starts GOOD
        state[1:] = next_state[:-1]
    return state


def gilbert_elliott_loss(
    rnd_transition: np.ndarray, rnd_loss: np.ndarray, p_percent, r_percent, one_minus_h_percent, one_minus_k_percent
) -> tuple[np.ndarray, np.ndarray]:
    """netem ``gemodel``: (lost, bad) per message, both (n,) bool."""
    bad = gilbert_elliott_states(rnd_transition, p_percent, r_percent)
    u = np.asarray(rnd_loss, dtype=np.int64)
    n = u.shape[0]
    loss_bad = np.broadcast_to(percent_to_u32(one_minus_h_percent), (n,))
    loss_good = np.broadcast_to(percent_to_u32(one_minus_k_percent), (n,))
    return below(u, np.where(bad, loss_bad, loss_good)), bad
