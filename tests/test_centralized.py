"""The centralized scheme (peer.model.schemes.centralized) against independent truths: the
equations of its docstring worked by hand on a trace, the closed-form steady state (each device
F_i/K_VC from the object), the timing convention (a user's view is the server's state of d steps
ago, exactly), Δ exactly 0 at equal delays, the config's derived server node, and in real
processes: the star on the wire, membership, and the server's death ending the run."""

from __future__ import annotations

import numpy as np
import pytest
from _runhelp import assert_no_peer_left

from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.analysis.metrics import delta_live
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import ConfigError, load, resolved
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model.params import human_indices, server_indices

SERVER = 3  # three users, then the server


def _cfg(*sets: str) -> dict:
    return resolved(load("configs/three_users_avg.yaml", ["scheme=centralized", *sets]))


def test_the_server_node_is_derived_after_the_users():
    cfg = _cfg()
    assert [u["role"] for u in cfg["users"]] == ["user", "user", "user", "server"]
    assert human_indices(cfg) == [0, 1, 2] and server_indices(cfg) == [SERVER]
    assert resolved(load("configs/three_users_avg.yaml", ["scheme=centralized"])) == cfg  # idempotent
    back = variant(cfg, {"scheme": "averaged"})  # another scheme: the server goes with it
    assert [u["role"] for u in back["users"]] == ["user"] * 3
    assert len(variant(cfg, {"users": {"count": 5}})["users"]) == 6
    given = ["users=[{force_n: 5}, {force_n: -5}, {role: server}]"]  # one written out is the derived one
    assert [u["role"] for u in _cfg(*given)["users"]] == ["user", "user", "server"]


@pytest.mark.parametrize(
    "sets, message",
    [
        (["users=[{force_n: 5}, {force_n: -5}, {role: server, force_n: 2}]"], "users[2].force_n: the server node"),
        (["users=[{role: server, force_n: 0}, {force_n: 1}, {force_n: -1}]"], "users[1]: a user after the server"),
        (["network.stale=extrapolate"], "network.stale: scheme 'centralized' takes 'hold'"),
    ],
)
def test_a_server_given_wrongly_is_one_line(sets, message):
    with pytest.raises(ConfigError) as caught:
        _cfg(*sets)
    assert str(caught.value).startswith(message) and "\n" not in str(caught.value), caught.value


def test_the_updates_are_the_docstrings_equations():
    """Worked by hand from the trace: the server sums K_VC(x_HDi(k−d) − x_O) + B_VC(ẋ_HDi(k−d) − ẋ_O)
    and integrates m_O; a user's view is the server's row k − d and its device feels F_VC from it."""
    cfg = _cfg("network.delay_ms=7", "duration_s=0.3", "users[1].coupling={stiffness: 1200, damping: 2}")
    tr = simulate(cfg)
    d, t = 7, 0.001
    m_o, b_o = 0.15, 5.0
    k_vc = np.array([2000.0, 1200.0, 2000.0])
    b_vc = np.array([3.0, 2.0, 3.0])
    for k in range(d + 1, 300):
        m = k - d  # the newest state usable at update k
        x_o, v_o = tr.x_copy[k - 1, SERVER], tr.v_copy[k - 1, SERVER]
        force = np.sum(k_vc * (tr.x_device[m, :3] - x_o) + b_vc * (tr.v_device[m, :3] - v_o))
        assert tr.f_coupling[k, SERVER] == pytest.approx(force, rel=1e-12, abs=1e-12)
        assert tr.x_copy[k, SERVER] == pytest.approx(x_o + t * v_o, rel=1e-12, abs=1e-15)
        assert tr.v_copy[k, SERVER] == pytest.approx(v_o + t * (force - b_o * v_o) / m_o, rel=1e-12, abs=1e-12)
        # every user's view: exactly the server's state of step k − d (the timing convention)
        assert np.array_equal(tr.x_copy[k, :3], np.full(3, tr.x_copy[m, SERVER]))
        x_hd, v_hd = tr.x_device[k - 1, :3], tr.v_device[k - 1, :3]
        f_vc = k_vc * (x_hd - tr.x_copy[k, :3]) + b_vc * (v_hd - tr.v_copy[k, :3])
        np.testing.assert_allclose(tr.f_coupling[k, :3], f_vc, rtol=1e-12, atol=1e-12)
    assert np.array_equal(tr.x_device[:, SERVER], tr.x_copy[:, SERVER])  # it has no device: the object's


def test_at_rest_each_device_is_its_force_over_k_vc_from_the_object():
    """The closed-form steady state: no motion, so F_h,i = K_VC (x_HDi − x_O) and Σ F_h = 0 holds the object."""
    cfg = _cfg("network.delay_ms=10", "duration_s=10")
    assert st.is_stable(cfg)
    tr = simulate(cfg)
    forces = np.array([u["force_n"] for u in cfg["users"][:3]])
    np.testing.assert_allclose(tr.x_device[-1, :3] - tr.x_copy[-1, SERVER], forces / 2000.0, rtol=1e-9, atol=1e-12)
    assert np.all(np.abs(tr.v_device[-1]) < 1e-12)


def test_equal_delays_give_an_exactly_coherent_object_unequal_ones_do_not():
    tr = simulate(_cfg("network.delay_ms=8"))
    assert st.is_stable(_cfg("network.delay_ms=8"))
    assert np.array_equal(tr.x_copy[:, :3], np.repeat(tr.x_copy[:, :1], 3, axis=1))  # one view, to the bit
    assert np.all(delta_live(tr.x_copy, tr.viewers) == 0.0)
    assert np.any(tr.x_copy[:, SERVER] != tr.x_copy[:, 0])  # the server is ahead of the views
    slow = simulate(_cfg("network.delay_ms=8", "network.links=[{src: 3, dst: 0, delay_ms: 12}]"))
    assert np.nanmax(delta_live(slow.x_copy, slow.viewers)) > 1e-3


def test_the_round_trip_lowers_the_maximum_k_vc():
    """The headline: the largest stable K_VC falls as the round trip grows (exact; below 10 ms it is
    not monotone: 4421, 3830, 3293, 4878 N/m at 1, 2, 5, 10 ms)."""
    limits = [st.boundary(_cfg(f"network.delay_ms={ms}"), "coupling.stiffness").value for ms in (10, 20, 50)]
    assert all(v is not None for v in limits)
    assert limits[0] > limits[1] > limits[2] > 0, limits
    assert st.stiffness_key(_cfg()) == "coupling.stiffness"


@pytest.mark.slow
def test_the_eigen_k_vc_boundary_is_the_simulated_one_within_1_percent():
    cfg = _cfg("network.delay_ms=20")
    b = st.boundary(cfg, "coupling.stiffness")
    assert b.value is not None
    assert st.simulate_stable(variant(cfg, {"coupling.stiffness": b.value * 0.99}), duration_s=10)
    assert not st.simulate_stable(variant(cfg, {"coupling.stiffness": b.value * 1.01}), duration_s=10)


# ---------------------------------------------------------------- real processes


@pytest.mark.processes
def test_lockstep_star_with_joins_and_leaves_is_the_reference():
    """Users join and leave around the server; the users hear the server alone (no state travels
    user to user), and lockstep peers equal the reference to the bit."""
    from haptic_coop.orchestrator.engine.run import execute

    sets = [
        "clock=lockstep",
        "duration_s=0.8",
        "network.delay_ms=4",
        "network.loss=10",
        "network.seed=5",
        "users=[{force_n: 5}, {force_n: -10, x0_m: 0.15}, {force_n: 5, join_s: 0.2}, {force_n: 1, leave_s: 0.5}]",
    ]
    cfg = _cfg(*sets)
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["exit_status"] == 0 and s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0, s["error"]
    assert s["n_users"] == 4 and s["servers"] == [4]
    ref = simulate(cfg)
    assert np.array_equal(res.trace.x_copy, ref.x_copy, equal_nan=True)
    for link in s["links"]:
        star = 4 in (link["src"], link["dst"])
        assert (link["sent"] > 0) == star, link
    assert sum(link["lost"] for link in s["links"]) > 0
    assert_no_peer_left(s)


@pytest.mark.processes
def test_the_servers_death_ends_the_run_with_exit_3_and_its_cause():
    from haptic_coop.orchestrator.engine.run import execute

    cfg = _cfg("clock=lockstep", "duration_s=1.0")
    res = execute(cfg, peer_args={SERVER: ["--fault", "raise_at:300"]})
    s = res.summary
    assert s["exit_status"] == 3 and s["failed_peers"] == [SERVER], s["error"]
    assert s["error"].startswith(f"the server (peer {SERVER}) failed at step 299"), s["error"]
    assert "users are stopped" in s["error"]
    assert s["replay_max_error_m"] == 0.0  # what they did was still the model's
    last = s["peers"][SERVER]["last_step"]
    after = res.trace.x_copy[last + 2 :, :3]  # from the first update without it: its last state, held
    assert after.size and np.all(after == res.trace.x_copy[last, SERVER])
    assert_no_peer_left(s)


@pytest.mark.processes
def test_a_users_death_leaves_the_object_to_the_others(tmp_path):
    """A user dies: the server drops it like any peer drops a dead one, the others go on; exit 3."""
    from haptic_coop.orchestrator.engine.run import execute

    cfg = _cfg("clock=lockstep", "duration_s=0.6", "network.delay_ms=3")
    res = execute(cfg, peer_args={1: ["--fault", "raise_at:200"]})
    s = res.summary
    assert s["exit_status"] == 3 and s["failed_peers"] == [1], s["error"]
    assert [p["steps"] for p in s["peers"] if p["index"] != 1] == [600, 600, 600]
    assert s["replay_max_error_m"] == 0.0 and s["reference_max_error_m"] == 0.0
    assert [leave["peer"] for leave in s["leaves"]] == [1]
    assert_no_peer_left(s)


@pytest.mark.processes
def test_realtime_run_with_a_server_is_its_replay(tmp_path):
    from haptic_coop.orchestrator.api.run import write_run
    from haptic_coop.orchestrator.engine.run import execute
    from haptic_coop.orchestrator.report.traces import read_npz

    cfg = _cfg("clock=realtime", "duration_s=0.5", "network.delay_ms=5")
    res = execute(cfg)
    s = res.summary
    assert s["exit_status"] == 0 and s["replay_max_error_m"] == 0.0, s["error"]
    assert s["servers"] == [SERVER] and s["n_users"] == 3
    write_run(tmp_path, res, run_id=s["run_id"])
    assert (tmp_path / "positions.png").stat().st_size > 0 and (tmp_path / "delta.png").stat().st_size > 0
    assert read_npz(tmp_path / "trace.npz")["servers"].tolist() == [SERVER]  # the figures tell it from a user
    assert_no_peer_left(s)
