"""Every registered coordination scheme (peer.model.schemes) against the same truths: the registry
names it once, the config takes it, lockstep peers equal the reference bit for bit with delay,
jitter and loss, the exact state matrix steps as the simulator does, the matrix a scheme writes
out equals the one probed from its update, the fast exact methods (modes, counted roots,
crossings) give the full matrix's ρ and boundaries, and the eigenvalue boundary agrees with the
simulated one within 1 %."""

from __future__ import annotations

import numpy as np
import pytest
from _runhelp import assert_no_peer_left, config

from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.analysis.linear import node_channels
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import ConfigError, load, resolved
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.params import n_steps
from haptic_coop.peer.model.site import first_message

REGISTERED = schemes.names()
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # unstable runs overflow on purpose


def test_the_registry_names_each_scheme_once():
    assert len(set(REGISTERED)) == len(REGISTERED) >= 2
    for name in REGISTERED:
        s = schemes.get(name)
        assert s.name == name and s.description
    with pytest.raises(schemes.SchemeError, match=r"^scheme: must be one of .traditional. or .averaged."):
        schemes.get("central")


@pytest.mark.parametrize("name", REGISTERED)
def test_the_config_takes_every_registered_scheme(name):
    assert resolved(load("configs/scaling.yaml", [f"scheme={name}"]))["scheme"] == name


def test_the_config_refuses_an_unknown_scheme_in_one_line():
    with pytest.raises(ConfigError) as caught:
        load("configs/scaling.yaml", ["scheme=central"])
    assert str(caught.value).startswith("scheme: must be one of") and "\n" not in str(caught.value)


def _cfg(name: str, *sets: str) -> dict:
    return resolved(load("configs/scaling.yaml", [f"scheme={name}", *sets]))


def _state(trace, k: int, lags: int) -> np.ndarray:
    """stability.state_matrix's state vector at step k, read off a trace."""
    parts = [trace.x_device[k], trace.v_device[k], trace.x_copy[k], trace.v_copy[k]]
    for lag in range(1, lags):
        parts += [trace.x_copy[k - lag], trace.v_copy[k - lag]]
    return np.concatenate(parts)


def _node_start(cfg: dict, trace, size: int) -> np.ndarray:
    """A stateful scheme's linear state at step 0 (orchestrator.analysis.linear.probed_node_matrix's
    layout): every node's state from the trace, a node's first linear field at its copy (wave's
    junction), every message in flight its sender's first (what a receiver holds before hearing)."""
    scheme = schemes.get(cfg["scheme"])
    n, terms = trace.n_users, st.node_terms(cfg)
    s = np.zeros(size)
    for f, column in enumerate((trace.x_device, trace.v_device, trace.x_copy, trace.v_copy)):
        s[f * n : (f + 1) * n] = column[0]
    if scheme.linear_node(n):
        s[4 * n : 5 * n] = trace.x_copy[0]
    base = (4 + scheme.linear_node(n)) * n
    lines, channel, channels = node_channels(scheme, terms, n)
    fields = scheme.linear_fields(terms)
    per = getattr(scheme, "per_receiver", False)
    for lag in range((size - base) // (fields * channels)):
        for src, dst in lines:
            first = first_message(cfg, src)
            pair = first[2 * dst : 2 * dst + 2] if per else first
            for f in range(fields):
                s[base + (lag * fields + f) * channels + channel[src, dst]] = pair[f]
    return s


@pytest.mark.parametrize("name", REGISTERED)
def test_the_state_matrix_steps_as_the_simulator(name):
    """With constant inputs the change of state e[k] = s[k] − s[k−1] obeys e[k+1] = A e[k]. A
    stateful scheme's state is more than a trace holds (its node, the messages in flight): from
    a known start, no drive, the rows of A^k s[0] that are the trace's must be the trace."""
    cfg = _cfg(name, "users={count: 4}", "network.delay_ms=3", "duration_s=0.1", "svo.mass_kg=0.6")
    if getattr(schemes.get(name), "stateful", False):
        starts = "users=[{force_n: 0, x0_m: 0.01}, {force_n: 0, x0_m: -0.02}, {force_n: 0, x0_m: 0.005}, {force_n: 0}]"
        cfg = _cfg(name, starts, "network.delay_ms=3", "duration_s=0.2", "svo.mass_kg=0.6")
        a, trace = st.state_matrix(cfg), simulate(cfg)
        s = _node_start(cfg, trace, len(a))
        n = trace.n_users
        for k in range(1, n_steps(cfg) + 1):
            s = a @ s
            np.testing.assert_allclose(s[:n], trace.x_device[k], rtol=1e-9, atol=1e-15)
            np.testing.assert_allclose(s[2 * n : 3 * n], trace.x_copy[k], rtol=1e-9, atol=1e-15)
        assert np.ptp(trace.x_device[-1]) > 1e-4  # the devices stayed apart: the test saw coupling work
        return
    a, lags, trace = st.state_matrix(cfg), int(st.link_delay_steps(cfg).max()), simulate(cfg)
    for k in range(lags + 2, n_steps(cfg)):
        e_now = _state(trace, k, lags) - _state(trace, k - 1, lags)
        e_next = _state(trace, k + 1, lags) - _state(trace, k, lags)
        assert np.allclose(a @ e_now, e_next, rtol=1e-9, atol=1e-15)


MODEL_CASES = [
    ("scaling.yaml", ["users={count: 4}", "network.delay_ms=3"]),
    ("scaling.yaml", ["users={count: 5}", "network.delay_ms=2", "integrator=semi_implicit_euler"]),
    ("scaling.yaml", ["users={count: 7}", "network.stale=extrapolate", "network.delay_ms=5"]),
    ("three_users_avg.yaml", ["network.links=[{src: 0, dst: 2, delay_ms: 6}]", "users[1].device={mass_kg: 0.9}"]),
    ("scenario_forces.yaml", ["network.delay_ms=2"]),  # a hand: its spring and damper on the device
]


@pytest.mark.parametrize("name", REGISTERED)
@pytest.mark.parametrize("path, sets", MODEL_CASES)
def test_the_probed_matrix_is_the_written_one(name, path, sets):
    """A scheme that writes its linear model out (``linear_model``) and the matrix derived by probing
    its own update with unit vectors (orchestrator.analysis.linear) agree, entry for entry."""
    if not hasattr(schemes.get(name), "linear_model"):
        pytest.skip(f"{name} writes no linear model out: the probed one is its only one")
    cfg = resolved(load(f"configs/{path}", [f"scheme={name}", *sets]))
    written, probed = st.state_matrix(cfg), st.state_matrix(cfg, derived=True)
    assert written.shape == probed.shape
    np.testing.assert_allclose(probed, written, rtol=1e-12, atol=1e-12 * np.abs(written).max())


@pytest.mark.parametrize("name", REGISTERED)
def test_the_fast_methods_are_the_full_matrix(name, monkeypatch):
    """Whatever path a scheme takes (its modes where it declares them, else the whole loop), the
    counted roots give each piece's dense ρ to 1e-9 and verdict, the whole phase's ρ is the full
    matrix's, and the boundary from the crossings is the bisected one to the resolution."""
    from haptic_coop.orchestrator.analysis import delayline

    cfg = _cfg(name, "network.delay_ms=12")
    live = list(range(len(cfg["users"])))
    rho = 0.0
    for piece in st._pieces(cfg, live):
        dense = float(np.max(np.abs(piece.deflate(piece.matrix))))
        line = st._line(piece)
        assert delayline.radius(line, free=piece.free) == pytest.approx(dense, rel=1e-9)
        assert (delayline.outside(line, 1.0 - st.MARGINAL_TOL, free=piece.free) == 0) == (dense < 1 - st.MARGINAL_TOL)
        rho = max(rho, dense)
    full = st.state_matrix(cfg)
    eig = np.linalg.eigvals(full)
    eig = eig[np.argsort(np.abs(eig - 1.0))][st.free_mode_count(cfg) :]  # the free modes at 1 set aside
    assert rho == pytest.approx(float(np.max(np.abs(eig))), rel=1e-9)
    for key in ("svo.mass_kg", st.stiffness_key(cfg)):
        fast = st.boundary(cfg, key)
        with monkeypatch.context() as m:
            m.setattr(st, "_crossing_bracket", lambda *args, **kwargs: None)
            slow = st.boundary(cfg, key)
        if slow.value is None:
            assert fast.value is None and fast.note == slow.note
        else:
            assert fast.value == pytest.approx(slow.value, rel=2e-6)


@pytest.mark.slow
@pytest.mark.parametrize("name", REGISTERED)
def test_the_eigen_boundary_is_the_simulated_one_within_1_percent(name):
    cfg = _cfg(name, "users={count: 4}", "network.delay_ms=3")
    b = st.boundary(cfg, "svo.mass_kg")
    assert b.value is not None
    assert st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 1.01}), duration_s=10)
    assert not st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 0.99}), duration_s=10)


@pytest.mark.processes
@pytest.mark.parametrize("name", REGISTERED)
def test_lockstep_peers_are_the_reference_bit_for_bit(name):
    from haptic_coop.orchestrator.engine.run import execute

    sets = ["network.delay_ms=3", "network.jitter_ms=2", "network.loss=15", "network.seed=11"]
    cfg = config("scaling.yaml", f"scheme={name}", "clock=lockstep", "duration_s=0.6", *sets)
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None and s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0, s["error"]
    ref = simulate(cfg)
    assert np.array_equal(res.trace.x_copy, ref.x_copy) and np.array_equal(res.trace.used_step, ref.used_step)
    assert sum(link["lost"] for link in s["links"]) > 0  # the shim did drop messages
    assert_no_peer_left(s)
