"""Scenarios against independent truth: force balances, the linear system's frequency response, the
exact stability analysis with a hand, and the membership rules read off the trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from test_model_steady_state import closed_form

from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import load, resolved, validate
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model.params import n_steps

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

PAPER = {"traditional": "configs/three_users_trad.yaml", "averaged": "configs/three_users_avg.yaml"}


def paper(scheme: str, *overrides: str) -> dict:
    return resolved(load(PAPER[scheme], list(overrides)))


def with_users(cfg: dict, users: list[dict], **changes) -> dict:
    return variant(cfg, {"users": users, **changes})


# ---------------------------------------------------------------- steady states from the force balance


def changing(kind: str, before: float, after: float) -> dict:
    """A force profile of ``kind`` that goes from ``before`` to ``after`` [N] within the first second."""
    return {
        "step": {"kind": "step", "at_s": 0.4, "before_n": before, "after_n": after},
        "ramp": {"kind": "ramp", "start_s": 0.2, "end_s": 0.9, "from_n": before, "to_n": after},
        "table": {"kind": "table", "t_s": [0.0, 0.3, 0.5, 0.8], "force_n": [before, after * 2, before, after]},
    }[kind]


@pytest.mark.parametrize("kind", ["step", "ramp", "table"])
@pytest.mark.parametrize("scheme", ["traditional", "averaged"])
def test_steady_state_after_a_change_in_force(kind, scheme):
    """After the forces change (summing to zero all along), the copies rest at the gaps the new
    forces' balance gives (F_T,i = F_h,i), around the unchanged mean."""
    before, after = [5.0, -10.0, 5.0], [8.0, -16.0, 8.0]
    base = paper(scheme, "duration_s=8")
    users = [
        {**u, "force_n": None, "force": changing(kind, b, a)}
        for u, b, a in zip(base["users"], before, after, strict=True)
    ]
    cfg = with_users(base, users)
    trace = simulate(cfg)
    x0 = [u["x0_m"] for u in users]
    want_copy, want_device = closed_form(
        scheme, after, x0, cfg["coordination"]["stiffness"], cfg["coupling"]["stiffness"]
    )
    assert np.allclose(trace.x_copy[-1], want_copy, rtol=0, atol=1e-10)
    assert np.allclose(trace.x_device[-1], want_device, rtol=0, atol=1e-10)
    assert np.array_equal(trace.f_human[-1], after)  # the profile's final value is the force applied


def test_csv_force_is_its_samples_and_settles_like_a_table(tmp_path):
    csv = tmp_path / "push.csv"
    csv.write_text("time,push\n0,5\n0.3,12\n0.5,5\n0.8,8\n")
    path = tmp_path / "scenario.yaml"
    users = [
        "{force: {kind: csv, path: push.csv, time_column: time, force_column: push}, x0_m: -0.15}",
        "{force: {kind: table, t_s: [0, 0.3, 0.5, 0.8], force_n: [-10, -24, -10, -16]}, x0_m: 0.15}",
        "{force: {kind: table, t_s: [0, 0.3, 0.5, 0.8], force_n: [5, 12, 5, 8]}, x0_m: -0.15}",
    ]
    path.write_text("duration_s: 8\nusers:\n" + "".join(f"  - {u}\n" for u in users))
    cfg = resolved(load(path))
    assert cfg["users"][0]["force"]["t_s"] == [0.0, 0.3, 0.5, 0.8]  # the samples travel in the config
    assert cfg["users"][0]["force"]["path"] == str(csv.resolve())
    trace = simulate(cfg)
    assert np.array_equal(trace.f_human[:, 0], trace.f_human[:, 2])  # the csv is the table of its samples
    want_copy, _ = closed_form("averaged", [8.0, -16.0, 8.0], [-0.15, 0.15, -0.15], 2000.0, 2000.0)
    assert np.allclose(trace.x_copy[-1], want_copy, rtol=0, atol=1e-10)
    t = (np.arange(1, 1001) - 1) / 1000.0  # update k samples the profile at (k - 1) / rate_hz
    assert np.allclose(trace.f_human[1:1001, 0], np.interp(t, [0, 0.3, 0.5, 0.8], [5, 12, 5, 8]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("scheme", ["traditional", "averaged"])
def test_drift_after_a_leave_with_unbalanced_forces(scheme):
    """User 2 (+5 N) leaves: the remaining −5 N moves the two survivors at the velocity the
    force balance gives, Σ F = N_live (b_HD + b_O) v, with copy gap F_T,0 / K_T and device
    gaps (F_i − b_HD v) / K_VC (with one-step links a neighbour's state is of the same step,
    so a uniform drift stretches no coupler)."""
    base = paper(scheme, "duration_s=7")
    users = [dict(u) for u in base["users"]]
    users[2]["leave_s"] = 1.0
    cfg = with_users(base, users)
    trace = simulate(cfg)
    b = cfg["device"]["damping"] + cfg["svo"]["damping"]
    v = (5.0 - 10.0) / (2 * b)
    k_t, k_vc, b_hd = cfg["coordination"]["stiffness"], cfg["coupling"]["stiffness"], cfg["device"]["damping"]
    end = -1
    assert not trace.live[end, 2] and np.isnan(trace.x_copy[end, 2])
    for column in (trace.v_copy, trace.v_device):
        assert column[end, :2] == pytest.approx([v, v], rel=1e-9)
    assert trace.x_copy[end, 0] - trace.x_copy[end, 1] == pytest.approx((5.0 - b * v) / k_t, rel=1e-7)
    for i, f in ((0, 5.0), (1, -10.0)):
        assert trace.x_device[end, i] - trace.x_copy[end, i] == pytest.approx((f - b_hd * v) / k_vc, rel=1e-7)
    verdict, basis = st.trace_verdict(cfg, trace)
    assert verdict and basis.startswith("trace from update 1002")  # a drift is not a divergence


def test_a_hand_holds_the_device_where_the_forces_balance():
    """Users 1 and 2 push −10 and +3 N; user 0 is a hand toward x_t = 0.02 m: at rest the hand
    takes up the rest, K_h (x_t − x_HD0) = −(Σ other forces), so x_HD0 = x_t + (−7)/K_h."""
    base = paper("averaged", "duration_s=10")
    hand = {"stiffness": 400.0, "damping": 6.0, "target": {"kind": "step", "at_s": 1.0, "before_m": 0, "after_m": 0.02}}
    users = [{"hand": hand, "x0_m": -0.15}, {"force_n": -10.0, "x0_m": 0.15}, {"force_n": 3.0, "x0_m": -0.15}]
    trace = simulate(with_users(base, users))
    assert trace.x_device[-1, 0] == pytest.approx(0.02 + (-7.0) / 400.0, abs=1e-10)
    assert trace.f_human[-1, 0] == pytest.approx(7.0, abs=1e-8)
    assert np.abs(trace.v_copy[-1]).max() < 1e-10


# ---------------------------------------------------------------- frequency response


def sine_amplitude(t: np.ndarray, y: np.ndarray, frequency_hz: float) -> float:
    """Amplitude of the f component of y(t) by least squares on [1, sin ωt, cos ωt]."""
    w = 2 * np.pi * frequency_hz * t
    coef, *_ = np.linalg.lstsq(np.column_stack([np.ones_like(t), np.sin(w), np.cos(w)]), y, rcond=None)
    return float(np.hypot(coef[1], coef[2]))


@pytest.mark.parametrize("scheme, frequency_hz", [("averaged", 2.0), ("traditional", 7.0), ("averaged", 40.0)])
def test_sine_force_amplitude_is_the_frequency_response(scheme, frequency_hz):
    """A sine force on user 0 alone: in steady state every copy moves at a·|C (e^{jωT} I − A)^{-1} B|."""
    base = paper(scheme, "duration_s=6")
    sine = {"kind": "sine", "amplitude_n": 1.5, "frequency_hz": frequency_hz, "phase_deg": 20.0}
    users = [{"force": sine, "x0_m": -0.15}, {"force_n": 0.0, "x0_m": 0.15}, {"force_n": 0.0, "x0_m": -0.15}]
    cfg = with_users(base, users)
    trace = simulate(cfg)
    rows = slice(4000, 6001)  # 2 s, whole periods, long after the transient (ρ ≈ 0.99 per step)
    n = 3
    for user, column in ((0, trace.x_copy), (1, trace.x_copy), (0, trace.x_device)):
        c = np.zeros(len(st.state_matrix(cfg)))
        c[(2 if column is trace.x_copy else 0) * n + user] = 1.0
        h = st.frequency_response(cfg, 0, c, frequency_hz)
        got = sine_amplitude(trace.t_s[rows], column[rows, user], frequency_hz)
        assert got == pytest.approx(1.5 * abs(h), rel=1e-6)


def test_hand_target_sine_amplitude_is_the_frequency_response():
    base = paper("averaged", "duration_s=6")
    target = {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 3.0}
    users = [
        {"hand": {"stiffness": 300.0, "damping": 8.0, "target": target}, "x0_m": -0.15},
        {"force_n": 0.0, "x0_m": 0.15},
        {"force_n": 0.0, "x0_m": -0.15},
    ]
    cfg = with_users(base, users)
    trace = simulate(cfg)
    c = np.zeros(len(st.state_matrix(cfg)))
    c[0] = 1.0  # x_HD of user 0
    h = st.frequency_response(cfg, 0, c, 3.0)
    got = sine_amplitude(trace.t_s[3000:], trace.x_device[3000:, 0], 3.0)
    assert got == pytest.approx(0.01 * abs(h), rel=1e-6)


# ---------------------------------------------------------------- exact stability with a hand


def hand_cfg(stiffness: float, damping: float = 5.0, scheme: str = "averaged", *overrides: str) -> dict:
    base = paper(scheme, *overrides)
    users = [dict(u) for u in base["users"]]
    users[0] = {
        **users[0],
        "force_n": None,
        "hand": {"stiffness": stiffness, "damping": damping, "target": {"kind": "constant", "position_m": -0.1}},
    }
    return with_users(base, users)


def full_state(trace, k, max_delay):
    parts = [trace.x_device[k], trace.v_device[k], trace.x_copy[k], trace.v_copy[k]]
    for lag in range(1, max_delay):
        parts += [trace.x_copy[k - lag], trace.v_copy[k - lag]]
    return np.concatenate(parts)


@pytest.mark.parametrize("delay", [1, 3])
def test_state_matrix_with_a_hand_is_the_simulator(delay):
    cfg = hand_cfg(250.0, 7.0, "traditional", "duration_s=0.1", f"network.delay_ms={delay}")
    a = st.state_matrix(cfg)
    trace = simulate(cfg)
    for k in range(delay + 2, n_steps(cfg)):
        e_now = full_state(trace, k, delay) - full_state(trace, k - 1, delay)
        e_next = full_state(trace, k + 1, delay) - full_state(trace, k, delay)
        assert np.allclose(a @ e_now, e_next, rtol=1e-9, atol=1e-15)


def test_a_stiff_hand_removes_the_translation_mode():
    cfg = hand_cfg(250.0)
    a, t = st.state_matrix(cfg), st.translation_mode(cfg)
    assert not st.translation_is_a_mode(cfg) and np.linalg.norm(a @ t - t) > 1e-3  # the hand pins the position
    values = np.linalg.eigvals(a)
    assert np.min(np.abs(values - 1)) > 1e-6
    assert len(st.deflated_eigenvalues(cfg)) == len(a)  # nothing deflated: the whole spectrum counts
    assert st.spectral_radius(cfg) == pytest.approx(np.max(np.abs(values)), abs=1e-12)


def test_a_damper_only_hand_keeps_the_translation_mode():
    cfg = hand_cfg(0.0, 9.0)
    a, t = st.state_matrix(cfg), st.translation_mode(cfg)
    assert st.translation_is_a_mode(cfg) and np.linalg.norm(a @ t - t) < 1e-12
    values = np.linalg.eigvals(a)
    near_one = np.abs(values - 1) < 1e-9
    assert near_one.sum() == 1
    assert len(st.deflated_eigenvalues(cfg)) == len(a) - 1
    assert st.spectral_radius(cfg) == pytest.approx(np.max(np.abs(values[~near_one])), abs=1e-9)


@pytest.mark.parametrize(
    "scheme, vary, stiffness", [("averaged", "svo.mass_kg", 300.0), ("traditional", "coordination.stiffness", 800.0)]
)
def test_eigen_and_simulated_boundaries_agree_with_a_hand(scheme, vary, stiffness):
    cfg = hand_cfg(stiffness, 5.0, scheme)
    b = st.boundary(cfg, vary).value
    assert b is not None
    safe, unsafe = (1.01, 0.99) if vary == "svo.mass_kg" else (0.99, 1.01)
    assert st.simulate_stable(variant(cfg, {vary: b * safe}), duration_s=10)
    assert not st.simulate_stable(variant(cfg, {vary: b * unsafe}), duration_s=10)


# ---------------------------------------------------------------- membership rules, read off the trace


def test_masses_are_resplit_and_gains_follow_the_live_count():
    """Traditional, 4 users, user 3 leaves at 0.5 s: from update 501 every copy is m_O/3 and
    its coordination gain 2 (its F_T is K_T Σ over the 2 live others): read off the trace's own
    forces and velocities (explicit Euler: Δv = T (F_VC − F_T − b_O v) / m_Oi)."""
    base = paper("traditional", "duration_s=1", "users={count: 4}", "svo.mass_kg=0.4")
    users = [dict(u) for u in base["users"]]
    users[3]["leave_s"] = 0.5
    cfg = with_users(base, users)
    tr = simulate(cfg)
    big_t, b_o, k_t, b_t = 1e-3, cfg["svo"]["damping"], 2000.0, 30.0
    for k, n_live in ((500, 4), (501, 3), (900, 3)):
        for i in range(n_live):
            m = (
                (tr.f_coupling[k, i] - tr.f_coordination[k, i] - b_o * tr.v_copy[k - 1, i])
                * big_t
                / (tr.v_copy[k, i] - tr.v_copy[k - 1, i])
            )
            assert m == pytest.approx(0.4 / n_live, rel=1e-9)
            others = [j for j in range(n_live) if j != i]
            f_t = sum(
                k_t * (tr.x_copy[k - 1, i] - tr.x_copy[k - 1, j]) + b_t * (tr.v_copy[k - 1, i] - tr.v_copy[k - 1, j])
                for j in others
            )
            assert tr.f_coordination[k, i] == pytest.approx(f_t, rel=1e-9, abs=1e-12)


def test_phase_verdicts_are_those_of_the_live_users_alone():
    base = paper("averaged", "duration_s=3")
    users = [dict(u) for u in base["users"]] + [{"force_n": 0.0, "x0_m": 0.0, "join_s": 1.0, "leave_s": 2.0}]
    users[0]["leave_s"] = 2.5
    cfg = with_users(base, users)
    verdicts = st.phase_verdicts(cfg)
    assert [v["live"] for v in verdicts] == [[0, 1, 2], [0, 1, 2, 3], [0, 1, 2], [1, 2]]
    assert [v["start_step"] for v in verdicts] == [1, 1001, 2001, 2501]
    assert [v["start_s"] for v in verdicts] == [0.0, 1.0, 2.0, 2.5]
    for v in verdicts:
        alone = variant(base, {"users": [users[i] | {"join_s": 0.0, "leave_s": None} for i in v["live"]]})
        assert v["n_live"] == len(v["live"]) and v["copy_mass_kg"] == pytest.approx(0.15 / v["n_live"])
        assert v["spectral_radius"] == pytest.approx(st.spectral_radius(alone), rel=1e-12)
    assert st.spectral_radius(cfg) == max(v["spectral_radius"] for v in verdicts)


def test_a_light_svo_is_unstable_only_in_the_crowded_phase():
    """m_O = 0.09 kg is stable for 3 averaged users (boundary 0.0758 kg) but not for 4 (0.091):
    the config is unstable because of the phase in which a fourth user is there."""
    base = paper("averaged", "duration_s=3", "svo.mass_kg=0.09")
    users = [dict(u) for u in base["users"]] + [{"force_n": 0.0, "join_s": 1.0, "leave_s": 2.0}]
    cfg = with_users(base, users)
    stable = [v["stable"] for v in st.phase_verdicts(cfg)]
    assert stable == [True, False, True] and not st.is_stable(cfg)
    assert not st.simulate_stable(cfg, duration_s=5)


def test_config_errors_of_scenarios():
    users = [{"force_n": 1.0}, {"force_n": -1.0}]
    with pytest.raises(ValueError, match=r"users\[1\]: needs exactly one of force_n"):
        validate({"users": [users[0], {"force_n": 1.0, "force": {"kind": "constant", "force_n": 1.0}}]})
    with pytest.raises(ValueError, match=r"users\[0\].join_s: must be < duration_s"):
        validate({"duration_s": 1.0, "users": [{**users[0], "join_s": 1.5}, users[1], users[1]]})
