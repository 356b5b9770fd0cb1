"""network.netem / network.loss: netem's distributions, correlation and loss models, over ≥ 100 000 draws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from network.shim.loss import gilbert_elliott_loss, gilbert_elliott_states
from network.shim.netem import NETEM_DIST_SCALE, crandom, dist_table, table_moments, tabledist
from network.shim.schedule import draws, link_schedule

N = 200_000
RATE = 1000.0


def _lag1(a) -> float:
    a = np.asarray(a, dtype=float)
    a = a - a.mean()
    return float((a[1:] * a[:-1]).mean() / (a * a).mean())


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
def test_delay_moments_match_netem(dist):
    mu, sigma = 50.0, 10.0
    s = link_schedule({"delay_ms": mu, "jitter_ms": sigma, "jitter_distribution": dist, "seed": 5}, 0, 1, N, RATE)
    t_mean, t_std = table_moments(dist)
    assert s.delay_ms.mean() == pytest.approx(mu + sigma * t_mean, rel=0.01)
    assert s.delay_ms.std() == pytest.approx(sigma * t_std, rel=0.03)
    if dist == "uniform":  # the kernel's default: delay ± jitter, flat
        assert s.delay_ms.min() >= mu - sigma and s.delay_ms.max() < mu + sigma
        assert s.delay_ms.std() == pytest.approx(sigma / math.sqrt(3), rel=0.02)
    if dist == "normal":  # jitter is the standard deviation
        assert s.delay_ms.std() == pytest.approx(sigma, rel=0.02)
        assert np.mean(np.abs(s.delay_ms - mu) < sigma) == pytest.approx(0.6827, abs=0.01)


def test_negative_delays_are_clipped_and_steps_follow():
    s = link_schedule({"delay_ms": 1.0, "jitter_ms": 5.0, "jitter_distribution": "normal"}, 0, 1, 10_000, RATE)
    assert s.delay_ms.min() == 0.0
    steps = s.usable_step - np.arange(10_000)
    assert steps.min() == 1 and np.array_equal(steps, np.maximum(1, np.rint(s.delay_ms)).astype(int))


@pytest.mark.parametrize("loss", [0.5, 1.0, 10.0, 50.0])
def test_random_loss_rate(loss):
    s = link_schedule({"loss": loss, "seed": 2}, 0, 1, N, RATE)
    assert abs(s.lost.mean() * 100 - loss) < 0.5


def test_loss_extremes():
    assert not link_schedule({"loss": 0.0}, 0, 1, 1000, RATE).lost.any()
    s = link_schedule({"loss": 100.0}, 0, 1, 1000, RATE)
    assert s.lost.all() and (s.usable_step == np.iinfo(np.int64).max).all()


def _bursts(lost: np.ndarray) -> np.ndarray:
    x = np.concatenate([[0], lost.astype(int), [0]])
    d = np.diff(x)
    return np.nonzero(d == -1)[0] - np.nonzero(d == 1)[0]


def test_gilbert_elliott_burst_length_and_stationary_loss():
    p, r = 1.0, 20.0
    s = link_schedule({"gemodel": {"p": p, "r": r}, "seed": 9}, 0, 1, N, RATE)
    # Simple Gilbert (1-h = 100 %, 1-k = 0): loss bursts are the BAD sojourns.
    assert s.lost.mean() == pytest.approx(p / (p + r), rel=0.05)
    assert _bursts(s.lost).mean() == pytest.approx(100 / r, rel=0.05)
    # Full Gilbert–Elliott: loss = π_G (1-k) + π_B (1-h)
    g = {"p": 3.0, "r": 25.0, "one_minus_h": 70.0, "one_minus_k": 2.0}
    s = link_schedule({"gemodel": g, "seed": 9}, 0, 1, N, RATE)
    pi_b = 3.0 / 28.0
    assert s.lost.mean() == pytest.approx((1 - pi_b) * 0.02 + pi_b * 0.70, abs=0.005)


def _ge_states_loop(u, p, r):
    """The chain stepped one message at a time with the same draw coupling."""
    pu, ru = round(p / 100 * 0xFFFFFFFF), round(r / 100 * 0xFFFFFFFF)
    bad, out = False, []
    for x in u.tolist():
        out.append(bad)
        if bad and x < ru:
            bad = False
        elif not bad and x >= 2**32 - pu:
            bad = True
    return np.array(out)


@pytest.mark.parametrize("p,r", [(1.0, 20.0), (70.0, 60.0), (100.0, 100.0), (0.0, 50.0), (30.0, 0.0)])
def test_gilbert_elliott_vectorised_chain_equals_loop(p, r):
    u = draws(1, 0, 1, 3, 20_000)
    assert np.array_equal(gilbert_elliott_states(u, p, r), _ge_states_loop(u, p, r))


def test_gilbert_elliott_time_varying_parameters():
    u = draws(1, 0, 1, 3, 4000)
    p = np.where(np.arange(4000) < 2000, 1.0, 80.0)
    r = np.where(np.arange(4000) < 2000, 60.0, 30.0)
    ref = []
    bad = False
    for m, x in enumerate(u.tolist()):
        ref.append(bad)
        pu, ru = round(p[m] / 100 * 0xFFFFFFFF), round(r[m] / 100 * 0xFFFFFFFF)
        if bad and x < ru:
            bad = False
        elif not bad and x >= 2**32 - pu:
            bad = True
    assert np.array_equal(gilbert_elliott_states(u, p, r), np.array(ref))
    lost, _ = gilbert_elliott_loss(u, draws(1, 0, 1, 4, 4000), p, r, 100.0, 0.0)
    assert lost[:2000].mean() < lost[2000:].mean()


def test_crandom_is_the_kernel_recursion():
    rnd = draws(3, 0, 1, 0, 1000)
    assert np.array_equal(crandom(rnd, 0.0, 12345), rnd)
    assert (crandom(rnd, 100.0, 777) == 777).all()  # ρ = 100 %: stuck at the seed state
    c = crandom(rnd, 25.0, 5)
    rho = round(0.25 * 0xFFFFFFFF) + 1
    last = 5
    for m in (0, 1, 2):
        last = (int(rnd[m]) * (2**32 - rho) + last * rho) >> 32
        assert c[m] == last


def test_correlation_raises_lag1_autocorrelation():
    base = {"delay_ms": 50.0, "jitter_ms": 10.0, "seed": 4}
    flat = link_schedule(base, 0, 1, 100_000, RATE).delay_ms
    corr = link_schedule({**base, "jitter_correlation": 60.0}, 0, 1, 100_000, RATE).delay_ms
    assert abs(_lag1(flat)) < 0.01
    assert _lag1(corr) > 0.5
    lflat = link_schedule({"loss": 30.0, "seed": 4}, 0, 1, 100_000, RATE).lost
    lcorr = link_schedule({"loss": 30.0, "loss_correlation": 60.0, "seed": 4}, 0, 1, 100_000, RATE).lost
    assert abs(_lag1(lflat)) < 0.01
    assert _lag1(lcorr) > 0.2


def test_tabledist_sigma_zero_is_exact():
    rnd = draws(0, 0, 1, 0, 100)
    assert (tabledist(7.25, 0.0, rnd, "pareto") == 7.25).all()
