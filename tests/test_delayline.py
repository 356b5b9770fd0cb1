"""Roots counted on a circle (orchestrator.analysis.delayline) against independent truths: the
roots of a scalar delay equation from numpy.roots, and the dense eigenvalues of every state
matrix this tool builds (each scheme, modes and full loops, hands, per-link delays, both
integrators, dead reckoning): the verdict on every case, near its boundary too, and ρ to 1e-9."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from haptic_coop.orchestrator.analysis import delayline
from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.config.variant import variant


def _shift_matrix(a: float, g: float, lag: int) -> np.ndarray:
    """s(k+1) = a s(k) + g s(k − lag) as a core of 1 and a delay line of ``lag`` blocks of 1."""
    n = 1 + lag
    m = np.zeros((n, n))
    m[0, 0] = a
    m[0, n - 1] += g
    m[1, 0] = 1.0
    for b in range(2, n):
        m[b, b - 1] = 1.0
    return m


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    a=hs.floats(-1.5, 1.5),
    g=hs.floats(-1.0, 1.0),
    lag=hs.integers(1, 60),
    r=hs.floats(0.7, 1.3),
)
def test_the_count_is_the_roots_of_the_delay_equation(a, g, lag, r):
    """z^(lag+1) − a z^lag − g: numpy.roots says how many lie outside |z| = r."""
    roots = np.roots([1.0, -a, *([0.0] * (lag - 1)), -g])
    if np.min(np.abs(np.abs(roots) - r)) < 1e-6:
        return  # a root on the circle: no count to compare
    line = delayline.split(_shift_matrix(a, g, lag), core=1, width=1)
    assert delayline.outside(line, r) == int(np.sum(np.abs(roots) > r))


def test_a_free_root_at_one_is_set_aside_and_checked():
    """a + g = 1 puts a root at exactly 1: divided out it counts neither way, and declaring one more
    free root than there is raises."""
    line = delayline.split(_shift_matrix(0.5, 0.5, 7), core=1, width=1)
    roots = np.roots([1.0, -0.5, *([0.0] * 6), -0.5])
    rest = np.delete(roots, np.argmin(np.abs(roots - 1.0)))
    assert delayline.nullity_at_one(line) == 1
    assert delayline.outside(line, 1.0 - 1e-9, free=1) == int(np.sum(np.abs(rest) >= 1.0 - 1e-9))
    assert delayline.radius(line, free=1) == pytest.approx(np.max(np.abs(rest)), rel=1e-9)


def test_what_is_not_a_delay_line_is_refused():
    m = _shift_matrix(0.5, 0.2, 4)
    m[3, 0] = 1.0  # a later block reads the core
    with pytest.raises(AssertionError, match="block 2 reads more"):
        delayline.split(m, core=1, width=1)


CASES = [
    ("three_users_avg.yaml", ["network.delay_ms=30"]),
    ("three_users_trad.yaml", ["network.delay_ms=25", "integrator=semi_implicit_euler"]),
    ("scaling.yaml", ["users={count: 6}", "network.delay_ms=40", "network.stale=extrapolate"]),
    ("scaling.yaml", ["users={count: 4}", "network.delay_ms=60", "svo.mass_kg=0.3"]),
    ("three_users_avg.yaml", ["network.links=[{src: 0, dst: 1, delay_ms: 12}]", "network.delay_ms=20"]),
    ("three_users_avg.yaml", ["users[1].device.mass_kg=0.6", "network.delay_ms=15"]),
    (
        "three_users_avg.yaml",
        [
            "users=[{hand: {stiffness: 300, damping: 10, target: {kind: constant, position_m: 0.1}}},"
            " {force_n: 2}, {hand: {stiffness: 200, damping: 5, target: {kind: constant, position_m: 0.0}}}]",
            "network.delay_ms=9",
        ],
    ),
    ("three_users_avg.yaml", ["scheme=wave", "network.delay_ms=12"]),
    ("three_users_avg.yaml", ["scheme=centralized", "network.delay_ms=10"]),
]


def _cfg(path: str, sets: list[str]) -> dict:
    return resolved(load(f"configs/{path}", sets))


def _both(cfg: dict) -> list[tuple[bool, bool, float, float]]:
    """Per piece of the phase: (counted verdict, dense verdict, counted ρ, dense ρ)."""
    out = []
    for piece in st._pieces(cfg, list(range(len(cfg["users"])))):
        eig = piece.deflate(piece.matrix)
        dense_rho = float(np.max(np.abs(eig)))
        line = st._line(piece)
        counted = delayline.outside(line, 1.0 - st.MARGINAL_TOL, free=piece.free) == 0
        out.append((counted, dense_rho < 1.0 - st.MARGINAL_TOL, delayline.radius(line, free=piece.free), dense_rho))
    return out


@pytest.mark.parametrize("path, sets", CASES)
def test_the_count_is_the_dense_solve_on_every_kind_of_loop(path, sets):
    """At the config and on both sides of its boundary along m_O, 1e-4 relative away: the same
    verdict, ρ to 1e-9, for every piece (a mode, or the whole loop)."""
    cfg = _cfg(path, sets)
    key = "svo.mass_kg"
    edge = st.boundary(cfg, key, resolution=1e-6).value
    assert edge is not None
    for value in (float(cfg["svo"]["mass_kg"]), edge * (1 - 1e-4), edge * (1 + 1e-4)):
        for counted, dense, rho_c, rho_d in _both(variant(cfg, {key: value}, validate_result=False)):
            assert counted == dense
            assert rho_c == pytest.approx(rho_d, rel=1e-9, abs=1e-12)


def test_the_faster_method_is_the_one_taken():
    """The verdict on a mode of 1002 states counts (its dense solve takes about 50 times longer);
    the paper's three users behind one step take the dense solve, and the method says so."""
    big = _cfg("scaling.yaml", ["users={count: 1000}", "network.delay_ms=500", "svo.mass_kg=50"])
    assert all(st._counts(p, radius=False) for p in st._pieces(big, list(range(1000))))
    assert st.method_detail(big).startswith("modal (") and "2 modes of 1002 states" in st.method_detail(big)
    small = _cfg("three_users_avg.yaml", [])
    assert not any(st._counts(p, radius=False) for p in st._pieces(small, [0, 1, 2]))
    assert st.method_detail(small).startswith("modal (dense)")


@settings(max_examples=25, deadline=None, derandomize=True)
@given(a=hs.floats(-0.95, 0.95), lag=hs.integers(1, 40))
def test_the_crossings_say_the_count_between_them(a, lag):
    """z^(lag+1) − a z^lag − g along g: from the count at g = 0.0123 and the crossings' changes,
    the count at the middle of every interval between crossings is numpy.roots' count there."""

    def line(g: float):
        return delayline.split(_shift_matrix(a, g, lag), core=1, width=1)

    def count(g: float) -> int:
        return int(np.sum(np.abs(np.roots([1.0, -a, *([0.0] * (lag - 1)), -g])) > 1.0))

    us = (0.0123, 0.3, 0.6)
    found = delayline.crossings((line(us[0]), line(us[1]), line(us[2])), us)
    assert found is not None
    g_at, change = found
    ahead = [(float(g), int(c)) for g, c in zip(g_at, change, strict=True) if 0.0123 < g < 3.0]
    if ahead and ahead[0][0] < 0.0123 + 1e-6:
        return  # a root on the circle at the start: no count to start from
    now = count(0.0123)
    for (g, c), nxt in zip(ahead, [*(g for g, _ in ahead[1:]), 3.0], strict=True):
        now += c
        if nxt - g > 1e-6:  # between crossings closer than this numpy.roots cannot tell
            assert now == count(0.5 * (g + nxt))


def test_a_det_not_affine_in_the_parameter_gives_no_crossings():
    """g² in the delayed term: the third line disagrees with the first two."""
    lines = tuple(delayline.split(_shift_matrix(0.3, g * g, 5), core=1, width=1) for g in (0.2, 0.4, 0.7))
    assert delayline.crossings(lines, (0.2, 0.4, 0.7)) is None


@pytest.mark.parametrize("path, sets", CASES)
def test_the_boundary_from_the_crossings_is_the_bisected_one(path, sets, monkeypatch):
    """Along m_O and the scheme's stiffness: the boundary from the crossings and three verdicts is
    the one the scan and bisection find, to the resolution (1e-6 relative)."""
    cfg = _cfg(path, sets)
    for key in ("svo.mass_kg", st.stiffness_key(cfg)):
        fast = st.boundary(cfg, key)
        with monkeypatch.context() as m:
            m.setattr(st, "_crossing_bracket", lambda *args, **kwargs: None)
            slow = st.boundary(cfg, key)
        assert (fast.value is None) == (slow.value is None) and fast.note == slow.note
        if fast.value is not None:
            assert fast.value == pytest.approx(slow.value, rel=2e-6)
            assert fast.evaluations <= slow.evaluations


def test_n_1000_at_500_ms_takes_three_verdicts():
    cfg = _cfg("scaling.yaml", ["users={count: 1000}", "network.delay_ms=500", "svo.mass_kg=50"])
    b = st.boundary(cfg, "coordination.stiffness")
    assert b.evaluations == 3
    assert b.value == pytest.approx(690.397, rel=1e-5)


def test_at_n_64_the_exact_boundary_is_the_simulated_one_within_1_percent():
    """The modes' K_T boundary at N = 64 and 20 ms against the reference simulation of all 64 users
    (every mode excited): stable 1 % below it, diverging 1 % above (ρ = 1 ∓ 1.8e-4 there: a factor
    0.58 or 1.73 over the 3 s simulated, which the detector tells apart; the simulation is deterministic)."""
    cfg = _cfg("scaling.yaml", ["users={count: 64}", "network.delay_ms=20", "svo.mass_kg=8"])
    b = st.boundary(cfg, "coordination.stiffness")
    assert b.value is not None
    assert st.simulate_stable(variant(cfg, {"coordination.stiffness": b.value * 0.99}), duration_s=3)
    assert not st.simulate_stable(variant(cfg, {"coordination.stiffness": b.value * 1.01}), duration_s=3)
