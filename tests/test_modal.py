"""The modal decomposition (orchestrator.analysis.modal) against the full dense matrix: on every
small symmetric case the spectral radius agrees to 1e-9 and the boundaries to 1e-6 relative; the
eigenvalues are the dense ones, multiplicities included; anything not symmetric goes dense."""

from __future__ import annotations

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis import modal
from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.config import load, resolved

HANDS = (
    "users=[{hand: {stiffness: 300, damping: 10, target: {kind: constant, position_m: 0.1}}},"
    " {hand: {stiffness: 300, damping: 10, target: {kind: constant, position_m: -0.1}}},"
    " {hand: {stiffness: 300, damping: 10, target: {kind: constant, position_m: 0.0}}}]"
)
SYMMETRIC = [
    ("three_users_avg.yaml", []),
    ("three_users_trad.yaml", []),
    ("scaling.yaml", ["users={count: 2}", "network.delay_ms=4"]),
    ("scaling.yaml", ["users={count: 5}", "network.delay_ms=3"]),
    ("scaling.yaml", ["users={count: 4}", "network.delay_ms=7", "network.stale=extrapolate"]),
    (
        "scaling.yaml",
        ["users={count: 6}", "network.delay_ms=2", "integrator=semi_implicit_euler", "scheme=traditional"],
    ),
    ("three_users_avg.yaml", [HANDS]),  # hands on every user: no translation mode to set aside
    ("three_users_avg.yaml", ["users[1].x0_m=0.4", "users[2].force_n=1"]),  # starts and pushes differ, not the loop
]


def _cfg(path: str, sets: list[str]) -> dict:
    return resolved(load(f"configs/{path}", sets))


def _dense(cfg: dict) -> np.ndarray:
    live = list(range(len(cfg["users"])))
    a = st.state_matrix(cfg)
    if st.translation_is_a_mode(cfg, live):
        return st._translation_deflated(a, st.translation_mode(cfg, live))
    return np.linalg.eigvals(a)


@pytest.mark.parametrize("path, sets", SYMMETRIC)
def test_the_modes_have_the_full_matrix_eigenvalues(path, sets):
    cfg = _cfg(path, sets)
    assert st.method_detail(cfg).startswith("modal (dense): 2 modes")
    fast, dense = st.deflated_eigenvalues(cfg), _dense(cfg)
    assert len(fast) == len(dense)
    assert abs(np.max(np.abs(fast)) - np.max(np.abs(dense))) < 1e-9
    # the same spectrum: each dense eigenvalue has a modal one beside it, to 1e-5 (the dense solve
    # splits an eigenvalue the N − 1 difference modes repeat by ~ε^(1/m)); the delay line's defective
    # eigenvalue 0 it scatters over a circle of ~1e-3 (ε^(1/d)), so those are left out
    big = dense[np.abs(dense) > 0.05]
    gap = np.abs(big[:, None] - fast[None, :]).min(axis=1)
    assert big.size > 4 and gap.max() < 1e-5, gap.max()


@pytest.mark.parametrize("vary", ["svo.mass_kg", "coordination.stiffness"])
def test_the_boundaries_are_the_dense_ones(vary, monkeypatch):
    cfg = _cfg("scaling.yaml", ["users={count: 4}", "network.delay_ms=5"])
    fast = st.boundary(cfg, vary).value
    monkeypatch.setattr(modal, "symmetry", lambda *a: None)  # every phase through the full matrix
    dense = st.boundary(cfg, vary).value
    assert fast == pytest.approx(dense, rel=1e-6)


@pytest.mark.parametrize(
    "sets",
    [
        ["users[1].device={mass_kg: 0.9}"],  # one user differs
        ["network.links=[{src: 0, dst: 2, delay_ms: 6}]"],  # one link differs
        ["scheme=wave"],  # a scheme that declares no modes
        ["users=[{force_n: 5}, {force_n: -5}, {hand: {stiffness: 300, target: {kind: constant, position_m: 0}}}]"],
    ],
)
def test_what_is_not_symmetric_goes_to_the_full_matrix(sets):
    cfg = _cfg("three_users_avg.yaml", sets)
    assert st.method_detail(cfg).startswith("dense:")


def test_the_cost_of_a_mode_does_not_grow_with_n():
    """N = 64 at 50 ms: 64 × 102 states for the full matrix, two modes of 102 for this (the verdict
    exact all the same); the dense solve would be refused past 2000 states."""
    cfg = _cfg("scaling.yaml", ["users={count: 64}", "network.delay_ms=50", "svo.mass_kg=8"])
    assert st.state_count(cfg) > st.MAX_STATES
    assert st.method_detail(cfg) == "modal (dense): 2 modes of 102 states (N = 64 equal users, one delay of 50 steps)"
    rho = st.spectral_radius(cfg)
    assert 0.9 < rho < 1.1
    assert len(st.deflated_eigenvalues(cfg)) == 64 * 102 - 1


def test_a_uniform_network_gives_its_one_delay_without_the_matrix():
    cfg = _cfg("scaling.yaml", ["users={count: 5}", "network.delay_ms=7", "network.playout_ms=9"])
    d = st.link_delay_steps(cfg)
    assert st.uniform_delay_steps(cfg) == 9 and np.all(d[~np.eye(5, dtype=bool)] == 9) and np.all(np.diag(d) == 0)
    linked = _cfg("scaling.yaml", ["users={count: 3}", "network.links=[{src: 0, dst: 1, delay_ms: 3}]"])
    assert st.uniform_delay_steps(linked) is None


@pytest.mark.parametrize(
    "count, message",
    [(1, "users.count: must be >= 2, got 1"), (10_001, "users.count: must be <= 10000, got 10001")],
)
def test_the_user_count_bound_is_said_as_a_bound(count, message):
    from haptic_coop.orchestrator.config import ConfigError

    with pytest.raises(ConfigError) as caught:
        _cfg("scaling.yaml", [f"users={{count: {count}}}"])
    assert str(caught.value) == message


def test_a_run_says_its_own_bound_before_starting_anything():
    from haptic_coop.orchestrator.config import ConfigError
    from haptic_coop.orchestrator.engine.run import MAX_PEERS, execute

    cfg = _cfg("scaling.yaml", [f"users={{count: {MAX_PEERS + 1}}}"])
    assert st.method_detail(cfg).startswith("modal")  # the analysis takes it
    with pytest.raises(ConfigError) as caught:
        execute(cfg)
    assert str(caught.value) == f"users.count: at most {MAX_PEERS} peer processes in a run, got {MAX_PEERS + 1}"


def test_the_mode_that_crosses_is_named():
    """The paper's averaged loop: a light copy shakes the copies against each other (a difference
    mode), a long delay swings them all together (the common mode); the full matrix names none."""
    from haptic_coop.orchestrator.api.stability import boundary_summary

    light = st.phase_verdicts(_cfg("three_users_avg.yaml", ["svo.mass_kg=0.05"]))[0]
    assert light["critical_mode"] == "difference" and light["spectral_radius"] > 1
    slow = st.phase_verdicts(_cfg("three_users_avg.yaml", ["network.delay_ms=150"]))[0]
    assert slow["critical_mode"] == "common" and slow["spectral_radius"] > 1
    assert boundary_summary(_cfg("three_users_avg.yaml", []), "svo.mass_kg")["critical_mode"] == "difference"
    linked = _cfg("three_users_avg.yaml", ["network.links=[{src: 0, dst: 2, delay_ms: 6}]"])
    assert st.phase_verdicts(linked)[0]["critical_mode"] is None
