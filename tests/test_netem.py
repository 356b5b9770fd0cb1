"""netem's arithmetic, function by function, and the statistics of 1e5 draws against netem's definitions.

The kernel formulas are written out here (or in test_netem_kernel.py's transcription, reused)
from Linux net/sched/sch_netem.c and iproute2 tc/q_netem.c, independently of the shim; the
shim's vectorised versions must give the same numbers on the same u32 stream. The
statistics use the textbook definitions of the models netem implements: a Bernoulli loss
rate, the Gilbert–Elliott and 4-state chains' stationary distributions and sojourns
(solved here from their transition matrices), the uniform/table delay moments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_netem_kernel import Crnd, KernelNetem, Prandom, Skb, _resolved

from haptic_coop.network.shim.netem import (
    INT_MAX,
    NETEM_DIST_SCALE,
    crandom,
    dist_table,
    packet_time_ns,
    percent_to_u32,
    table_moments,
    tabledist,
)
from haptic_coop.network.shim.schedule import draws, link_schedule, wire_bytes

N = 100_000
RATE = 1000.0


def _lag1(a) -> float:
    a = np.asarray(a, dtype=float)
    a = a - a.mean()
    return float((a[1:] * a[:-1]).mean() / (a * a).mean())


def _bursts(lost: np.ndarray) -> np.ndarray:
    x = np.concatenate([[0], lost.astype(int), [0]])
    d = np.diff(x)
    return np.nonzero(d == -1)[0] - np.nonzero(d == 1)[0]


def _binomial_tol(p: float, n: int, sigmas: float = 4.5) -> float:
    return sigmas * math.sqrt(p * (1 - p) / n) + 1e-12


def _sched(network: dict, n: int = N):
    return link_schedule(_resolved(network), 0, 1, n, RATE)


class _Fixed(Prandom):
    """prandom_u32_state fed one given u32 sequence, whatever the call site (for single functions)."""

    def __init__(self, values):
        self.values, self.i = list(values), 0

    def u32(self, site, skb):
        self.i += 1
        return self.values[self.i - 1]


# ---------------------------------------------------------------- single functions


def test_tables_are_netem_shaped():
    for name in ("normal", "pareto", "paretonormal"):
        t = dist_table(name)
        assert t.shape == (4096,) and t.min() >= -32768 and t.max() <= 32767
        assert np.all(np.diff(t) >= 0)  # generated as inverse CDFs
    mean, std = table_moments("normal")
    assert abs(mean) < 0.005 and std == pytest.approx(1.0, rel=0.01)
    # pareto.c: u = 1 gives (1 - 1.5)·4/3·8192; the tail is capped at 32767 (4σ)
    assert dist_table("pareto")[0] == round(-0.5 * 4 / 3 * NETEM_DIST_SCALE)
    assert dist_table("pareto")[-1] == 32767
    # paretonormal.c: (normal + 3·pareto)/4 entry by entry, C integer division; its normal part
    # is not clipped to 16 bits first, so only entry 0 (normal below -4σ) differs from the tables'.
    pn = dist_table("paretonormal")
    combined = np.trunc((dist_table("normal") + 3 * dist_table("pareto")) / 4).astype(int)
    assert np.array_equal(pn[1:], combined[1:]) and pn[0] < combined[0]


@pytest.mark.parametrize("dist", ["uniform", "normal", "pareto", "paretonormal"])
def test_tabledist_is_the_kernels_arithmetic(dist):
    """sch_netem.c tabledist, table and uniform (dist == NULL) branches, to the ns: σ not a multiple
    of 8192 (the split (σ % 8192)·t + (σ / 8192)·t and its ±4096 rounding matter), σ = 1, σ = INT_MAX."""
    rnd = draws(11, 0, 1, 0, 20_000)
    rng = np.random.default_rng(5)
    sigma = rng.integers(1, 50_000_000, rnd.shape[0])
    sigma[:3] = [1, INT_MAX, 8191]
    mu = rng.integers(0, 200_000_000, rnd.shape[0])
    table = None if dist == "uniform" else dist_table(dist).tolist()
    kern = KernelNetem.__new__(KernelNetem)
    kern.q = {"high_bits": False}
    kern.prng = _Fixed(rnd.tolist())
    expected = [
        kern.tabledist(int(m), int(s), None, "delay", Skb(0, False, 0), table) for m, s in zip(mu, sigma, strict=True)
    ]
    assert tabledist(mu, sigma, rnd, dist).tolist() == expected
    assert (tabledist(mu, 0, rnd, dist) == mu).all()  # σ = 0: μ, and no draw


@pytest.mark.parametrize("rho_percent", [0.0, 25.0, 50.0, 99.0, 100.0])
def test_get_crandom_is_the_kernels_recursion(rho_percent):
    """sch_netem.c get_crandom: answer = (value·(2^32 − ρ') + last·ρ') >> 32, ρ' = ρ + 1; ρ = 0 leaves last alone."""
    rnd = draws(3, 0, 1, 0, 5000)
    rho = int(percent_to_u32(rho_percent))
    kern = KernelNetem.__new__(KernelNetem)
    kern.prng = _Fixed(rnd.tolist())
    state = Crnd(777)
    state.rho = rho
    expected = [kern.get_crandom(state, "delay", Skb(0, False, 0)) for _ in range(rnd.shape[0])]
    assert crandom(rnd, rho, 777).tolist() == expected
    if rho_percent == 100.0:
        assert set(expected) == {777}  # stuck at the seed state, as the kernel is
    # Only calls with a correlation move the state: masking calls out is giving them ρ = 0.
    mask = np.arange(rnd.shape[0]) % 3 == 0
    got = crandom(rnd, np.where(mask, rho, 0), 777)
    state.last = 777
    for i, value in enumerate(rnd.tolist()):
        kern.prng = _Fixed([value])
        want = kern.get_crandom(state if mask[i] else None, "delay", Skb(0, False, 0))
        assert got[i] == want


def test_packet_time_ns_is_the_kernels():
    """sch_netem.c packet_time_ns: + packet_overhead, whole cells of cell_size + cell_overhead, · 1e9 / rate."""
    rng = np.random.default_rng(2)
    length = rng.integers(40, 1500, 3000)
    for rate_bps, po, cs, co in [(125_000, 0, 0, 0), (1_000_000, 24, 0, 0), (300_000, -4, 48, 5), (17, 0, 53, -3)]:
        kern = KernelNetem.__new__(KernelNetem)
        kern.q = {"rate": rate_bps, "packet_overhead": po, "cell_size": cs, "cell_overhead": co}
        assert packet_time_ns(length, rate_bps, po, cs, co).tolist() == [kern.packet_time_ns(int(x)) for x in length]


# ---------------------------------------------------------------- delay


@pytest.mark.parametrize("dist", ["uniform", "normal", "pareto", "paretonormal"])
def test_delay_moments_match_netem(dist):
    mu, sigma = 50.0, 10.0
    s = _sched({"delay_ms": mu, "jitter_ms": sigma, "jitter_distribution": dist, "seed": 5})
    t_mean, t_std = table_moments(dist)
    assert s.delay_ms.mean() == pytest.approx(mu + sigma * t_mean, rel=0.01)
    assert s.delay_ms.std() == pytest.approx(sigma * t_std, rel=0.03)
    if dist == "uniform":  # the kernel's default: delay ± jitter, flat, in whole ns
        assert s.delay_ms.min() >= mu - sigma and s.delay_ms.max() < mu + sigma
        assert s.delay_ms.std() == pytest.approx(sigma / math.sqrt(3), rel=0.02)
    if dist == "normal":  # jitter is the standard deviation
        assert s.delay_ms.std() == pytest.approx(sigma, rel=0.02)
        assert np.mean(np.abs(s.delay_ms - mu) < sigma) == pytest.approx(0.6827, abs=0.01)


@pytest.mark.parametrize("rho", [50.0, 90.0])
def test_uniform_jitter_correlation_barely_changes_anything_as_in_the_kernel(rho):
    """``delay 100ms 10ms 50%``: the kernel's (rnd % 2σ) keeps the low bits of get_crandom's output,
    so the delays keep std σ/√3 = 5.77 ms and almost no autocorrelation."""
    s = _sched({"delay_ms": 100.0, "jitter_ms": 10.0, "jitter_correlation": rho, "seed": 3})
    assert s.delay_ms.std() == pytest.approx(10 / math.sqrt(3), rel=0.02)
    assert abs(_lag1(s.delay_ms)) < 0.02


@pytest.mark.parametrize("rho", [50.0, 90.0])
def test_high_bits_mode_is_correlated_and_narrower(rho):
    """jitter_correlation_mode: high_bits (not netem's): the AR(1) average x = (1−ρ)u + ρ·x' read by its high
    bits: lag-1 autocorrelation ρ, std σ/√3 · √((1−ρ)/(1+ρ)) (3.33 ms at 50 %, 1.32 ms at 90 %)."""
    r = rho / 100
    s = _sched(
        {"delay_ms": 100.0, "jitter_ms": 10.0, "jitter_correlation": rho, "jitter_correlation_mode": "high_bits"}
    )
    assert s.delay_ms.std() == pytest.approx(10 / math.sqrt(3) * math.sqrt((1 - r) / (1 + r)), rel=0.04)
    assert _lag1(s.delay_ms) == pytest.approx(r, abs=0.02)


def test_negative_delays_are_sent_at_once_and_steps_follow():
    s = _sched({"delay_ms": 1.0, "jitter_ms": 5.0, "jitter_distribution": "normal"}, 10_000)
    assert s.delay_ms.min() == 0.0
    steps = s.usable_step - np.arange(10_000)
    assert steps.min() == 1 and np.array_equal(steps, np.maximum(1, np.rint(s.delay_ms)).astype(int))


# ---------------------------------------------------------------- loss


@pytest.mark.parametrize("loss", [0.5, 1.0, 10.0, 50.0])
def test_random_loss_rate(loss):
    s = _sched({"loss": loss, "seed": 2})
    assert s.lost.mean() == pytest.approx(loss / 100, abs=_binomial_tol(loss / 100, N))


def test_loss_extremes():
    assert not _sched({"loss": 0.0}, 1000).lost.any()
    s = _sched({"loss": 100.0}, 1000)
    assert s.lost.all() and (s.usable_step == np.iinfo(np.int64).max).all()


def test_loss_correlation_raises_lag1_autocorrelation():
    lflat = _sched({"loss": 30.0, "seed": 4}).lost
    lcorr = _sched({"loss": 30.0, "loss_correlation": 60.0, "seed": 4}).lost
    assert abs(_lag1(lflat)) < 0.015
    assert _lag1(lcorr) > 0.2


@pytest.mark.parametrize("p", [1.0, 10.0, 50.0])
def test_gemodel_p_alone_is_bernoulli_as_tc_makes_it(p):
    """tc since 90f0b587: r = 1 − p, 1−h = 100 %, 1−k = 0, so ``loss gemodel p`` loses p (not p/(1+p) as
    with the old r = 100 %), in runs of mean length 1/(1 − p)."""
    s = _sched({"gemodel": {"p": p}, "seed": 9})
    assert s.lost.mean() == pytest.approx(p / 100, abs=_binomial_tol(p / 100, N, 6))
    assert _bursts(s.lost).mean() == pytest.approx(1 / (1 - p / 100), rel=0.05)


def test_gilbert_elliott_stationary_loss_and_burst_length():
    p, r = 1.0, 20.0
    s = _sched({"gemodel": {"p": p, "r": r}, "seed": 9})
    # Simple Gilbert (1-h = 100 %, 1-k = 0): loss bursts are the BAD sojourns (the loss is decided
    # in the state before the transition), stationary π_B = p/(p+r), mean sojourn 1/r.
    assert s.lost.mean() == pytest.approx(p / (p + r), rel=0.06)
    assert _bursts(s.lost).mean() == pytest.approx(100 / r, rel=0.05)
    # Full Gilbert–Elliott: loss = π_G (1-k) + π_B (1-h)
    g = {"p": 3.0, "r": 25.0, "one_minus_h": 70.0, "one_minus_k": 2.0}
    s = _sched({"gemodel": g, "seed": 9})
    pi_b = 3.0 / 28.0
    assert s.lost.mean() == pytest.approx((1 - pi_b) * 0.02 + pi_b * 0.70, abs=0.005)


def _four_state_matrix(p13, p31, p32, p23, p14):
    """The GI model's transition matrix over (1: TX gap, 2: TX burst, 3: lost burst, 4: lost gap), in fractions."""
    return np.array(
        [
            [1 - p13 - p14, 0, p13, p14],
            [0, 1 - p23, p23, 0],
            [p31, p32, 1 - p31 - p32, 0],
            [1, 0, 0, 0],
        ]
    )


@pytest.mark.parametrize(
    "gi",
    [
        {"p13": 5.0, "p31": 40.0, "p32": 20.0, "p23": 30.0, "p14": 2.0},
        {"p13": 10.0},  # tc's defaults: p31 = 1 − p13, p32 = 0, p23 = 1, p14 = 0 (Bernoulli)
        {"p13": 2.0, "p31": 10.0, "p32": 50.0, "p23": 60.0, "p14": 5.0},
    ],
)
def test_four_state_stationary_loss_and_runs(gi):
    """Stationary π solved from the matrix (πP = π); a packet is lost iff the chain enters 3 or 4, so the
    loss rate is π3 + π4; a run of losses is one visit to 4, or a stay in 3 (mean run length follows)."""
    full = {"p31": 100 - gi["p13"], "p32": 0.0, "p23": 100.0, "p14": 0.0, **gi}
    frac = {k: v / 100 for k, v in full.items()}
    P = _four_state_matrix(frac["p13"], frac["p31"], frac["p32"], frac["p23"], frac["p14"])
    w, v = np.linalg.eig(P.T)
    pi = np.real(v[:, np.argmin(abs(w - 1))])
    pi = pi / pi.sum()
    runs_per_packet = pi[0] * (frac["p13"] + frac["p14"]) + pi[1] * frac["p23"]
    s = _sched({"loss_state": gi, "seed": 13})
    assert s.lost.mean() == pytest.approx(pi[2] + pi[3], rel=0.05)
    assert _bursts(s.lost).mean() == pytest.approx((pi[2] + pi[3]) / runs_per_packet, rel=0.05)


# ---------------------------------------------------------------- duplicate, corrupt, reorder


@pytest.mark.parametrize("loss,dup", [(0.0, 20.0), (10.0, 20.0), (50.0, 30.0), (100.0, 10.0)])
def test_duplicate_then_loss_rates(loss, dup):
    """netem_enqueue: count = 1 + dup − lost, the clone takes its own loss draw. So a message is lost
    with probability L(1 − D) and arrives twice with D(1 − L)²."""
    L, D = loss / 100, dup / 100
    s = _sched({"loss": loss, "duplicate": dup, "delay_ms": 5.0, "seed": 21})
    assert s.lost.mean() == pytest.approx(L * (1 - D), abs=_binomial_tol(L * (1 - D), N))
    assert s.duplicated.mean() == pytest.approx(D * (1 - L) ** 2, abs=_binomial_tol(D * (1 - L) ** 2, N))


def test_duplicate_correlation_raises_lag1_autocorrelation():
    flat = _sched({"duplicate": 40.0, "seed": 1}).duplicated
    corr = _sched({"duplicate": 40.0, "duplicate_correlation": 60.0, "seed": 1}).duplicated
    assert abs(_lag1(flat)) < 0.015 and _lag1(corr) > 0.2


def test_corrupt_rate():
    s = _sched({"corrupt": 2.0, "duplicate": 10.0, "seed": 6})
    copies = (~s.lost).sum() + s.duplicated.sum()
    assert s.corrupted.sum() / copies == pytest.approx(0.02, abs=_binomial_tol(0.02, int(copies)))
    # a message with every copy corrupted is never usable
    gone = s.corrupted == (1 + s.duplicated.astype(int))
    assert gone.any() and (s.usable_step[gone] == np.iinfo(np.int64).max).all()


@pytest.mark.parametrize("percent,gap", [(25.0, 1), (25.0, 5), (60.0, 3)])
def test_reorder_rate_with_gap(percent, gap):
    """After a reordered packet, gap − 1 go delayed for sure, then each is reordered with probability P:
    a renewal cycle of (gap − 1) + 1/P packets, so a fraction P / (1 + (gap − 1)·P) skips the delay."""
    P = percent / 100
    s = _sched({"delay_ms": 10.0, "reorder": {"percent": percent, "gap": gap}, "seed": 8})
    want = P / (1 + (gap - 1) * P)
    assert s.reordered.mean() == pytest.approx(want, abs=_binomial_tol(want, N, 6))
    assert (s.delay_ms[s.reordered > 0] == 0).all() and (s.delay_ms[s.reordered == 0] == 10.0).all()
    assert (s.usable_step - np.arange(N))[s.reordered > 0].max() == 1  # usable at m + max(1, 0)


# ---------------------------------------------------------------- rate, limit


def test_rate_adds_the_serialisation_delay_when_the_link_keeps_up():
    """tts = max(last, now + delay) + packet_time: with room between packets, delay + len·8/rate exactly."""
    bits = 2_000_000
    s = _sched({"delay_ms": 5.0, "rate": {"bits_per_s": bits}}, 20_000)
    pt_ns = wire_bytes(0, np.arange(20_000)) * NSEC_PER_S // (bits // 8)
    assert np.array_equal(np.rint(s.delay_ms * 1e6).astype(np.int64), 5_000_000 + pt_ns)


NSEC_PER_S = 1_000_000_000


def test_rate_overload_fills_the_queue_and_drops_at_the_limit():
    """Offered one packet per ms, the rate serves one per 2 ms: the tfifo fills to ``limit`` and then half
    the messages are dropped; the survivors wait limit · 2 ms; departures are 2 ms apart."""
    size = int(wire_bytes(0, 5000))  # every message from step 256 on has this size
    bits = size * 8 * 500  # packet time 2 ms
    s = _sched({"delay_ms": 0.0, "rate": {"bits_per_s": bits}, "limit": 100}, 20_000)
    steady = slice(5000, 20_000)
    assert s.lost[steady].mean() == pytest.approx(0.5, abs=0.01)
    assert s.overlimit[steady].sum() == s.lost[steady].sum()
    sent = np.flatnonzero(~s.lost[steady]) + 5000
    dep = sent + s.delay_ms[sent]
    assert np.allclose(np.diff(np.sort(dep)), 2.0)
    assert s.delay_ms[sent].mean() == pytest.approx(100 * 2.0, rel=0.02)


def test_default_limit_drops_a_long_delay_as_netem_does():
    """limit 1000 (tc's default) at one packet per ms: a 1.5 s delay keeps ~1500 packets queued."""
    s = _sched({"delay_ms": 1500.0}, 4000)
    # 0 … 999 fill the queue; 1000 … 1499 meet it full; each of 0 … 999 leaving (from 1.5 s on) makes room
    # for one of 1500 … 2499; then 2500 … 2999 meet it full again.
    assert not s.lost[:1000].any() and s.lost[1000:1500].all()
    assert not s.lost[1500:2500].any() and s.lost[2500:3000].all() and s.overlimit[s.lost].all()
    assert not _sched({"delay_ms": 1500.0, "limit": 2000}, 4000).lost.any()


def test_slots_carry_at_most_their_packet_budget():
    """slot 1–3 ms, packets 4: netem_dequeue draws the next slot when a slot's 4 packets are out, so no
    instant releases more than 4, and packets leave in bursts; the link carries up to 4 per ~2 ms, more
    than the one per ms offered, so nothing queues up to the limit."""
    net = {"delay_ms": 1.0, "jitter_ms": 3.0, "slot": {"min_delay_ms": 1.0, "max_delay_ms": 3.0, "packets": 4}}
    s = _sched(net, 20_000)
    assert not s.lost.any()
    leave = np.rint((np.arange(20_000) + s.delay_ms) * 1e6).astype(np.int64)
    _, per_instant = np.unique(leave, return_counts=True)
    assert per_instant.max() == 4 and (per_instant > 1).mean() > 0.3
    assert s.delay_ms.mean() > 1.0 + 0.5  # waiting for slots
    # with too small a budget (3 per 2–5 ms) the link is slower than the load: the queue fills to the limit
    slow = _sched({**net, "slot": {"min_delay_ms": 2.0, "max_delay_ms": 5.0, "packets": 3}}, 20_000)
    assert slow.overlimit.sum() > 1000
