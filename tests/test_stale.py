"""network.stale: extrapolate — a stale neighbour state dead-reckoned by (k − m)·T·v (IEEE 1278 DIS).

Checked against independent truths: the formula itself on a hand-made case, the state
matrix against the simulator's step-to-step changes (the simulator is independent code),
eigenvalue and simulated boundaries within 1 %, the unchanged steady state (velocities
vanish, so dead reckoning adds nothing), and the peer's own Site code against the reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import load, resolved, variant
from haptic_coop.peer.model.couplers import dead_reckoned
from haptic_coop.peer.model.params import n_steps

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def cfg_of(name="three_users_avg.yaml", *sets):
    return resolved(load(f"configs/{name}", ["network.stale=extrapolate", *sets]))


def test_formula():
    assert dead_reckoned(1.0, 2.0, 3, 1e-3) == 1.0 + 0.003 * 2.0
    x, v, lag = np.array([1.0, -1.0]), np.array([0.5, 4.0]), np.array([1, 5])
    assert np.array_equal(dead_reckoned(x, v, lag, 1e-3), np.array([1.0 + 0.001 * 0.5, -1.0 + 0.005 * 4.0]))


def test_a_delayed_neighbour_is_extrapolated_in_the_simulation():
    # Two users, a 4-step delay: at update k user 0 couples to x_1[k-4] + 4·T·v_1[k-4].
    cfg = cfg_of("three_users_trad.yaml", "users={count: 2}", "network.delay_ms=4", "duration_s=0.05")
    tr = simulate(cfg, backend="floats")
    k, m, dt = 30, 26, 1e-3
    x_ref = dead_reckoned(tr.x_copy[m, 1], tr.v_copy[m, 1], k - m, dt)
    p_k, p_b = cfg["coordination"]["stiffness"], cfg["coordination"]["damping"]
    expected = p_k * (tr.x_copy[k - 1, 0] - x_ref) + p_b * (tr.v_copy[k - 1, 0] - tr.v_copy[m, 1])
    assert tr.f_coordination[k, 0] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    "name, sets",
    [
        ("three_users_avg.yaml", ("network.delay_ms=3",)),
        ("three_users_trad.yaml", ("network.delay_ms=1", "svo.mass_kg=0.5")),
        ("three_users_avg.yaml", ("network.links=[{src: 0, dst: 2, delay_ms: 5}]",)),
    ],
)
def test_state_matrix_is_the_simulator(name, sets):
    cfg = cfg_of(name, "duration_s=0.1", *sets)
    a = st.state_matrix(cfg)
    dmax = int(st.link_delay_steps(cfg).max())
    trace = simulate(cfg)

    def full(k):
        parts = [trace.x_device[k], trace.v_device[k], trace.x_copy[k], trace.v_copy[k]]
        for lag in range(1, dmax):
            parts += [trace.x_copy[k - lag], trace.v_copy[k - lag]]
        return np.concatenate(parts)

    for k in range(dmax + 2, n_steps(cfg)):
        assert np.allclose(a @ (full(k) - full(k - 1)), full(k + 1) - full(k), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    "scheme_file, delay", [("three_users_avg.yaml", 1), ("three_users_trad.yaml", 3), ("three_users_avg.yaml", 6)]
)
def test_eigen_and_simulated_boundaries_agree(scheme_file, delay):
    cfg = cfg_of(scheme_file, f"network.delay_ms={delay}")
    b = st.boundary(cfg, "svo.mass_kg")
    assert b.value is not None
    assert st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 1.01}), duration_s=10)
    assert not st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 0.99}), duration_s=10)


def test_steady_state_is_the_force_balance_whatever_the_policy():
    # At rest every velocity is 0, so dead reckoning changes nothing: the traditional gap 5 N / K_T.
    for stale in ("hold", "extrapolate"):
        cfg = resolved(load("configs/three_users_trad.yaml", [f"network.stale={stale}", "duration_s=10"]))
        x = simulate(cfg).x_copy[-1]
        assert x[0] - x[1] == pytest.approx(5.0 / cfg["coordination"]["stiffness"], rel=1e-6)


def test_both_backends_and_the_peer_are_bit_identical():
    from test_scenarios_peer import compare, emulate

    for sets in (
        ("network.delay_ms=2",),
        ("network.jitter_ms=2", "network.delay_ms=3", "network.loss=10"),
        ("users=[{force_n: 5, x0_m: -0.1}, {force_n: -5, x0_m: 0.1, join_s: 0.05}, {force_n: 0}]",),
    ):
        cfg = cfg_of("three_users_avg.yaml", "duration_s=0.2", *sets)
        a, b = simulate(cfg, backend="floats"), simulate(cfg, backend="arrays")
        for name in ("x_copy", "v_copy", "x_device", "f_coordination"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), (sets, name)
        recorders, drops = emulate(cfg)
        compare(cfg, recorders, drops)
