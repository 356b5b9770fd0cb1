"""The wave scheme (peer.model.schemes.wave) against independent truths: the wave transform's
power identity F·ẋ = (u² − v²)/2, the energy a lossless line must conserve and a lossy one
lose, the eigenvalues the derivation predicts (N + (N−1)(N−2)/2 free modes at exactly 1), static
force transmission, the wire's version 3, and the delays at which averaged coordination fails."""

from __future__ import annotations

import math
import zlib

import msgpack
import numpy as np
import pytest

from haptic_coop.network.wire.codec import CodecError, decode_state, encode_state, encode_vector
from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.analysis.reference import simulate, usable_steps
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.peer.model.dynamics import SiteState
from haptic_coop.peer.model.params import site_params
from haptic_coop.peer.model.schemes import wave


def _cfg(*sets: str) -> dict:
    return resolved(load("configs/three_users_avg.yaml", ["scheme=wave", *sets]))


def test_a_line_port_carries_the_power_its_waves_say():
    """With ε = 0 the junction is the physical one: per line, the power it sends into the line,
    −F_l·ẋ_J with F_l = √(2 b_l) a − b_l ẋ_J, is (u² − a²)/2 (Niemeyer & Slotine's identity)."""
    cfg = _cfg("coordination.wave_absorption=0")
    w, p = wave.wave_params(cfg), site_params(cfg, 0)
    rng = np.random.default_rng(3)
    for _ in range(50):
        state = SiteState(*rng.normal(size=4))
        a = list(rng.normal(size=2))
        x_j = float(rng.normal())
        b_line = wave.line_impedance(w, 2)
        v_j = wave.junction(p, b_line, state, x_j, a)
        out, _ = wave.reflected(w, v_j, b_line, a, [0.0, 0.0])
        for a_l, u_l in zip(a, out, strict=True):
            force = math.sqrt(2 * b_line) * a_l - b_line * v_j
            assert -force * v_j == pytest.approx((u_l**2 - a_l**2) / 2, rel=1e-12, abs=1e-12)


def test_the_absorbing_reflection_never_returns_more_than_it_gets():
    """R(z) = −[(1 − ε) + ε z⁻¹] on the deviations: over any sequence, Σ out² ≤ Σ in² (|R| ≤ 1)."""
    w = wave.wave_params(_cfg())
    rng = np.random.default_rng(5)
    dev = [0.0, 0.0, 0.0]
    e_in = e_out = 0.0
    for _ in range(2000):
        a = list(rng.normal(size=3))
        out, dev = wave.reflected(w, 0.0, 10.0, a, dev)  # a still junction: only reflection
        e_in += sum(x * x for x in a)
        e_out += sum(x * x for x in out)
    assert e_out < e_in


HAND = "{hand: {stiffness: 300, damping: 10, target: {kind: constant, position_m: 0.0}}, x0_m: 0.0}"
FORCE = "{force_n: 1.0, x0_m: 0.01}"


@pytest.mark.parametrize(
    "sets, modes",
    [
        ((), 4),  # N = 3: 3 positions + 1 static line-force cycle
        (("users={count: 5, force_n: 0}",), 5 + 6),
        (("coordination.wave_attenuation=0.01",), 3),  # a lossy line holds no static force
        (("coordination.wave_drift_gain=5",), 1 + 1),  # the drift correction ties the positions
        ((f"users=[{HAND}, {HAND}, {FORCE}]",), 1 + 2),  # hands take static forces: L − N + a of them
        ((f"users=[{HAND}, {HAND}, {FORCE}]", "coordination.wave_drift_gain=5"), 0 + 1),
        ((f"users=[{HAND}, {HAND}, {FORCE}, {FORCE}]", "coordination.wave_attenuation=0.01"), 2),
    ],
)
def test_the_free_modes_are_the_derived_ones(sets, modes):
    cfg = _cfg("network.delay_ms=4", *sets)
    eigenvalues = np.linalg.eigvals(st.state_matrix(cfg))
    assert int(np.sum(np.abs(eigenvalues - 1) < 1e-10)) == modes == st.free_mode_count(cfg)
    verdict = st.phase_verdicts(cfg)[0]
    assert verdict["stable"] and not verdict["marginal"] and verdict["spectral_radius"] < 1 - 1e-6


def test_a_phase_with_one_live_user_has_its_verdict():
    cfg = _cfg("users=[{force_n: 5}, {force_n: -5, leave_s: 1.0}]")
    assert [(v["n_live"], v["stable"], v["free_modes"]) for v in st.phase_verdicts(cfg)] == [(2, True, 2), (1, True, 1)]


def test_lossless_reflections_are_marginal_not_stable():
    """ε = 0, α = 0: waves that cancel at every junction circulate for ever (|λ| = 1 to rounding)."""
    verdict = st.phase_verdicts(_cfg("network.delay_ms=10", "coordination.wave_absorption=0"))[0]
    assert verdict["marginal"] and not verdict["stable"]
    assert abs(verdict["spectral_radius"] - 1) < 1e-12


def test_a_static_force_goes_through_the_lines():
    """Users' constant forces (5, −10, 5 N) come to rest: the lines carry the static force. An
    attenuating line cannot (its static force decays), and the copies drift apart at a constant speed."""
    settled = simulate(_cfg("duration_s=10", "network.delay_ms=10"))
    assert np.abs(settled.v_copy[-1]).max() < 1e-9
    drifting = simulate(_cfg("duration_s=10", "network.delay_ms=10", "coordination.wave_attenuation=0.01"))
    assert np.abs(drifting.v_copy[-1]).max() > 1e-4


def test_the_lines_generate_no_energy_with_any_delay_jitter_or_loss():
    for sets, exact in (
        (("network.delay_ms=7",), True),
        (("network.delay_ms=5", "network.jitter_ms=3"), False),
        (("network.delay_ms=2", "network.loss=10"), False),
        (("network.delay_ms=2", "coordination.wave_attenuation=0.02"), False),
    ):
        cfg = _cfg(*sets)
        energy = wave.ledger(cfg, simulate(cfg), usable_steps(cfg))
        assert energy["passive"]
        e_in = sum(line["energy_in_j"] for line in energy["lines"])
        assert e_in > 1.0  # the lines did carry energy
        if exact:  # nothing lost: what went in came out or is still in the line
            assert abs(energy["generated_j"]) <= energy["rounding_j"]
        else:
            assert energy["generated_j"] < -1e-3 * e_in


def test_the_drift_correction_brings_the_copies_together_after_losses():
    spread = {}
    for gain in (0, 5):
        trace = simulate(_cfg("duration_s=10", "network.loss=5", f"coordination.wave_drift_gain={gain}"))
        spread[gain] = float(np.ptp(trace.x_copy[-1]))
    assert spread[5] < spread[0] / 5
    # what the couplers' deflection leaves without loss, 5/K_T + 10/K_T = 7.5 mm, plus the losses' latest drift
    assert 0.0075 <= spread[5] < 0.012


def test_wave_stays_stable_where_averaged_fails():
    """The paper's parameters (N = 3, m_O = 0.15 kg, K_T = 2000 N/m): averaged is unstable at 200 ms, wave is not."""
    averaged = resolved(load("configs/three_users_avg.yaml", ["network.delay_ms=200"]))
    assert st.is_stable(resolved(load("configs/three_users_avg.yaml", ["network.delay_ms=50"])))
    assert not st.is_stable(averaged)
    assert st.is_stable(_cfg("network.delay_ms=200"))


def test_version_3_carries_each_receiver_its_own_pair():
    values = [0.0, 0.5, 1.25, 0.5, -2.0, 0.5]
    payload = encode_vector("run", 0, 9, values, 1 << 40)
    for slot in range(3):
        msg = decode_state(payload, slot)
        assert (msg.sender, msg.step, msg.x_copy, msg.v_copy) == (0, 9, values[2 * slot], values[2 * slot + 1])
    with pytest.raises(CodecError) as e:
        decode_state(payload, 3)  # no pair for a fourth receiver
    assert e.value.reason == "wrong_length"
    with pytest.raises(CodecError) as e:
        decode_state(payload)  # a receiver that expects version 2
    assert e.value.reason == "wrong_length"
    with pytest.raises(CodecError) as e:
        decode_state(encode_state("run", 0, 9, 0.1, 0.2, 1 << 40), 0)  # version 2 where 3 is expected
    assert e.value.reason == "wrong_length"
    with pytest.raises(CodecError) as e:
        body = msgpack.packb([3, "run", 0, 9, [0.0, True], 1 << 40])
        decode_state(body + zlib.crc32(body).to_bytes(4, "little"), 0)  # a bool is not a float
    assert e.value.reason == "wrong_type"


def test_dead_reckoning_is_refused_in_one_line():
    """A wave is used once, never extrapolated: network.stale: extrapolate has no meaning for it."""
    from haptic_coop.orchestrator.config import ConfigError

    with pytest.raises(ConfigError) as caught:
        _cfg("network.stale=extrapolate")
    assert str(caught.value) == "network.stale: scheme 'wave' takes 'hold', got 'extrapolate'"


def test_a_jitter_buffer_plays_every_sample_out_at_one_delay():
    """network.playout_ms P ≥ the longest drawn delay: every message used at exactly m + P/T, none
    superseded, so the wave lines lose nothing to jitter (their energy balance is exact again)."""
    from haptic_coop.network.shim.schedule import link_schedule, used_steps

    cfg = _cfg("network.delay_ms=5", "network.jitter_ms=1", "network.playout_ms=9")
    raw = link_schedule({**cfg["network"], "playout_ms": 0.0}, 0, 1, 2001, 1000.0)
    drawn = raw.usable_step - np.arange(2001)
    assert len(set(drawn)) > 1 and drawn.max() <= 9  # the delays vary, all within the buffer
    used = used_steps(link_schedule(cfg["network"], 0, 1, 2001, 1000.0), 2000)
    assert np.array_equal(used[9:], np.arange(2000 - 8))  # update k takes message k − 9, for every k
    assert st.link_delay_steps(cfg)[1, 0] == 9  # the exact analysis sees the buffer's delay
    energy = wave.ledger(cfg, simulate(cfg), usable_steps(cfg))
    assert abs(energy["generated_j"]) <= energy["rounding_j"]
    unbuffered = _cfg("network.delay_ms=5", "network.jitter_ms=1")
    assert wave.ledger(unbuffered, simulate(unbuffered), usable_steps(unbuffered))["generated_j"] < -1.0


@pytest.mark.processes
def test_lockstep_peers_behind_a_jitter_buffer_are_the_reference(tmp_path):
    from _runhelp import assert_no_peer_left, config

    from haptic_coop.orchestrator.engine.run import execute

    sets = ("network.delay_ms=4", "network.jitter_ms=2", "network.playout_ms=6", "network.loss=5")
    cfg = config("three_users_avg.yaml", "scheme=wave", "clock=lockstep", "duration_s=0.8", *sets)
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None and s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert s["energy"]["passive"] and s["energy"]["generated_j"] < 0  # the losses, not the jitter
    assert_no_peer_left(s)


def test_the_ledger_counts_the_waves_the_junctions_took():
    """Not a restatement of the ledger's own rule: the waves the junctions actually took in (caught
    in the scheme's step, joins, leaves, loss and jitter included) carry exactly the ledger's
    energy out; a junction that reused a held wave would take in more than the ledger counts."""
    cfg = resolved(
        load(
            "configs/scenario_membership.yaml",
            ["scheme=wave", "network.loss=10", "network.jitter_ms=1", "network.delay_ms=3"],
        )
    )
    taken_sq = []
    original = wave.incoming

    def spy(w, b_line, x_j, fresh, positions):
        out = original(w, b_line, x_j, fresh, positions)
        taken_sq.append(sum(a * a for a in out))
        return out

    wave.incoming = spy
    try:
        trace = simulate(cfg)
    finally:
        wave.incoming = original
    energy = wave.ledger(cfg, trace, usable_steps(cfg))
    e_out = sum(line["energy_out_j"] for line in energy["lines"])
    assert e_out > 1.0 and sum(taken_sq) * 0.5 / cfg["rate_hz"] == pytest.approx(e_out, rel=1e-12)
    assert energy["passive"]


def test_a_diverged_run_is_not_shown_passive():
    cfg = _cfg("svo.mass_kg=0.01", "duration_s=3")  # far below the minimum mass: overflows
    energy = wave.ledger(cfg, simulate(cfg), usable_steps(cfg))
    assert energy["passive"] is False and energy["generated_j"] is None


def test_the_largest_version_3_message_fits():
    """256 users, the longest run id, the largest sender, step and clock: within MAX_VECTOR_SIZE."""
    from haptic_coop.network.wire.codec import MAX_RUN_ID_CHARS, MAX_VECTOR, MAX_VECTOR_SIZE

    payload = encode_vector("r" * MAX_RUN_ID_CHARS, 2**31 - 1, 2**62, [1e300] * MAX_VECTOR, 2**64 - 1)
    assert len(payload) == MAX_VECTOR_SIZE
    assert decode_state(payload, MAX_VECTOR // 2 - 1).x_copy == 1e300
    with pytest.raises(CodecError):
        decode_state(encode_vector("run", 0, 1, [0.0, 0.0, 0.0], 1 << 40), 0)  # an odd vector
