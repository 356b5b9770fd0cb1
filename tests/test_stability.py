"""The exact eigenvalue analysis against the simulator and against the paper's Table I."""

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model.params import n_steps

# Unstable runs overflow on purpose.
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def cfg_of(scheme="averaged", n=3, delay_steps=1, *extra):
    path = f"configs/three_users_{'avg' if scheme == 'averaged' else 'trad'}.yaml"
    sets = [f"network.delay_ms={delay_steps}"] + ([f"users={{count: {n}}}"] if n != 3 else []) + list(extra)
    return resolved(load(path, sets))


def full_state(trace, k, max_delay):
    """The state vector of stability.state_matrix at step k, read off a trace."""
    parts = [trace.x_device[k], trace.v_device[k], trace.x_copy[k], trace.v_copy[k]]
    for lag in range(1, max_delay):
        parts += [trace.x_copy[k - lag], trace.v_copy[k - lag]]
    return np.concatenate(parts)


@pytest.mark.parametrize(
    "scheme, n, d, extra",
    [
        ("averaged", 3, 1, ()),
        ("traditional", 4, 3, ("integrator=semi_implicit_euler",)),
        ("averaged", 3, 6, ("users[1].device={mass_kg: 0.9, damping: 2}", "users[2].coupling={stiffness: 900}")),
        ("traditional", 2, 2, ("network.links=[{src: 0, dst: 1, delay_ms: 4}]",)),
    ],
)
def test_state_matrix_is_the_simulator(scheme, n, d, extra):
    # With constant inputs the change of state e[k] = s[k] - s[k-1] obeys e[k+1] = A e[k];
    # the simulator is independent code (peer.dynamics), so this checks every entry of A.
    cfg = cfg_of(scheme, n, d, "duration_s=0.1", "svo.mass_kg=0.5", *extra)
    if scheme == "averaged" and n == 3:
        cfg = cfg_of(scheme, n, d, "duration_s=0.1")
    a = st.state_matrix(cfg)
    dmax = int(st.link_delay_steps(cfg).max())
    trace = simulate(cfg)
    for k in range(dmax + 2, n_steps(cfg)):
        e_now = full_state(trace, k, dmax) - full_state(trace, k - 1, dmax)
        e_next = full_state(trace, k + 1, dmax) - full_state(trace, k, dmax)
        assert np.allclose(a @ e_now, e_next, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("scheme, n, d", [("traditional", 3, 1), ("averaged", 6, 4), ("traditional", 2, 10)])
def test_eigenvalue_one_is_uniform_translation(scheme, n, d):
    cfg = cfg_of(scheme, n, d)
    a = st.state_matrix(cfg)
    values, vectors = np.linalg.eig(a)
    near_one = np.abs(values - 1) < 1e-9
    assert near_one.sum() == 1
    v = np.real(vectors[:, np.argmax(near_one)])
    v = v / v[0]
    t = st.translation_mode(cfg)
    assert np.allclose(v, t / t[0], atol=1e-9)
    # Positions equal, velocities zero:
    assert np.allclose(v[n : 2 * n], 0) and np.allclose(v[3 * n : 4 * n], 0)
    # and the deflated spectrum is the rest of it.
    # The rest of the spectrum survives deflation (the delay line's eigenvalues at 0 are
    # defective, so only the ones away from 0 are well conditioned enough to compare).
    rest, deflated = values[~near_one], st.deflated_eigenvalues(cfg)
    for lam in deflated[np.abs(deflated) > 0.05]:
        assert np.min(np.abs(rest - lam)) < 1e-7
    assert st.spectral_radius(cfg) == pytest.approx(np.max(np.abs(rest)), abs=1e-12)


@pytest.mark.parametrize(
    "scheme, vary, exact",
    [
        ("traditional", "svo.mass_kg", 0.1410060),
        ("averaged", "svo.mass_kg", 0.0757560),
        ("traditional", "coordination.stiffness", 32002.06),
        ("averaged", "coordination.stiffness", 34006.50),
    ],
)
def test_paper_setup_boundaries(scheme, vary, exact):
    b = st.boundary(cfg_of(scheme), vary)
    assert b.value == pytest.approx(exact, rel=2e-6)
    assert b.stable_side == st.STABLE_SIDE[vary]
    good, bad = b.bracket
    assert abs(good - bad) <= 1e-6 * good
    assert st.is_stable(variant(cfg_of(scheme), {vary: good}))
    assert not st.is_stable(variant(cfg_of(scheme), {vary: bad}))


def test_grid_search_reproduces_table_one():
    assert st.grid_search(cfg_of("traditional"), "svo.mass_kg", 0.001).value == pytest.approx(0.142)
    assert st.grid_search(cfg_of("averaged"), "svo.mass_kg", 0.001).value == pytest.approx(0.076)


# Eigen against simulation over N and delay, one scheme per combination to keep CI short:
# the simulated verdict must flip within 1 % of the exact boundary.
AGREEMENT = [
    ("traditional" if (i + j) % 2 else "averaged", n, d)
    for i, n in enumerate((2, 3, 5, 8))
    for j, d in enumerate((1, 4, 10))
]


@pytest.mark.slow
@pytest.mark.parametrize("scheme, n, d", AGREEMENT)
def test_simulation_agrees_with_eigen_within_one_percent(scheme, n, d):
    cfg = cfg_of(scheme, n, d)
    b = st.boundary(cfg, "svo.mass_kg")
    assert b.value is not None
    assert st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 1.01}), duration_s=10)
    assert not st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 0.99}), duration_s=10)


@pytest.mark.slow
@pytest.mark.parametrize("scheme, vary", [("traditional", "svo.mass_kg"), ("averaged", "coordination.stiffness")])
def test_simulated_bisection_matches_eigen(scheme, vary):
    cfg = cfg_of(scheme, 3, 1)
    exact = st.boundary(cfg, vary).value
    searched = st.boundary(cfg, vary, method="simulate", resolution=1e-3)
    assert searched.value == pytest.approx(exact, rel=0.01)


def test_semi_implicit_agrees_too():
    cfg = cfg_of("averaged", 4, 2, "integrator=semi_implicit_euler")
    b = st.boundary(cfg, "coordination.stiffness").value
    assert st.simulate_stable(variant(cfg, {"coordination.stiffness": b * 0.99}))
    assert not st.simulate_stable(variant(cfg, {"coordination.stiffness": b * 1.01}))


def test_diverges_on_settled_and_exploding_runs():
    stable = simulate(cfg_of("averaged", 3, 1, "duration_s=10"))
    assert not st.diverges(stable)
    unstable = simulate(cfg_of("traditional", 3, 2, "duration_s=2"))  # ρ ≈ 1.24
    assert st.diverges(unstable)


def test_history_mode_ignores_a_late_kick_but_not_growth():
    """A realtime run is kicked when a message is late: the kick must not read as divergence."""
    cfg = cfg_of("averaged", 3, 1, "duration_s=2")
    from haptic_coop.orchestrator.analysis.reference import scheduled_used_steps

    used = scheduled_used_steps(cfg)
    used[1850, 0, 1] = 100  # once, near the end, peer 0 used a state of peer 1 from the transient
    kicked = simulate(cfg, used_step=used)
    assert st.diverges(kicked)  # the sharp test is for exact (lockstep) runs
    assert not st.diverges(kicked, against="history")
    unstable = simulate(cfg_of("traditional", 3, 1, "duration_s=1.5", "svo.mass_kg=0.139"))
    assert st.diverges(unstable, against="history")


def test_the_pure_module_knows_only_its_own_methods():
    # "distributed" runs real peers: orchestrator.engine.distributed_stability, not this pure module
    with pytest.raises(ValueError, match="method must be one of"):
        st.boundary(cfg_of(), "svo.mass_kg", method="distributed")


def test_boundary_and_grid_from_the_unstable_side():
    cfg = cfg_of("traditional")
    light = variant(cfg, {"svo.mass_kg": 0.05})
    assert not st.is_stable(light)
    assert st.boundary(light, "svo.mass_kg").value == pytest.approx(st.boundary(cfg, "svo.mass_kg").value, rel=2e-6)
    assert st.grid_search(light, "svo.mass_kg", 0.001).value == pytest.approx(0.142)
    stiff = variant(cfg, {"coordination.stiffness": 40000.0})
    assert st.grid_search(stiff, "coordination.stiffness", 100.0).value == pytest.approx(32000.0)


@pytest.mark.slow
def test_no_crossing_is_reported_not_invented():
    # N = 16 at m_O = 0.15 with a 10-step delay: unstable whatever K_T.
    b = st.boundary(cfg_of("averaged", 16, 10), "coordination.stiffness")
    assert b.value is None and b.bracket is None and "unstable" in b.note
