"""The model against closed-form truth: the force balance at rest and the conserved Σ b·x."""

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis.metrics import delta
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import load, resolved, variant


@pytest.mark.parametrize(
    "path, gap",
    [
        # At rest F_T,i = F_h,i. Traditional: K_T (2x1 - x2 - x3) = F1 → x1 - x2 = F1/K_T.
        ("configs/three_users_trad.yaml", 5.0 / 2000.0),
        # Averaged: K_T (x1 - (x2 + x3)/2) = F1 → x1 - x2 = 2 F1/K_T.
        ("configs/three_users_avg.yaml", 2 * 5.0 / 2000.0),
    ],
)
def test_steady_state_gap_and_mean(path, gap):
    cfg = resolved(load(path, ["duration_s=5"]))
    x = simulate(cfg).x_copy[-1]
    assert x[0] - x[1] == pytest.approx(gap, rel=1e-6)
    assert x[2] == pytest.approx(x[0], abs=1e-12)
    # With Td = one step, Σ_i F_T,i = 0 at every update, so Σ (m v + b x) is conserved
    # exactly; at rest 5 Σ x_HD + 5 Σ x_O = 5·(-0.15) and Σ x_HD = Σ x_O: mean = -0.025 m.
    assert x.mean() == pytest.approx(-0.025, abs=1e-12)
    assert delta(x) == pytest.approx(gap * np.sqrt(2) / 3, rel=1e-6)


# ---------------------------------------------------------------- any N, both schemes


def closed_form(scheme, forces, x0, k_t, k_vc):
    """Steady copy and device positions [m] from the force balance at rest, F_T,i = F_VC,i = F_h,i.

    traditional: F_T,i = K_T Σ_j (x_i - x_j) = K_T (N x_i - S)         → x_i - x̄ = F_i / (N K_T)
    averaged:    F_T,i = K_T (x_i - (S - x_i)/(N-1)) = K_T (N x_i - S)/(N-1) → x_i - x̄ = (N-1) F_i / (N K_T)
    The mean: with a one-step delay Σ_i F_T,i = 0 at every update, so Σ (m ẋ + b x) over all
    bodies is conserved; with b_HD = b_O and Σ F = 0 (so Σ x_HD = Σ x_O at rest), x̄ = Σ x0 / 2N.
    """
    f = np.asarray(forces, dtype=float)
    n = len(f)
    gain = 1.0 / (n * k_t) if scheme == "traditional" else (n - 1) / (n * k_t)
    x_copy = np.sum(x0) / (2 * n) + gain * f
    return x_copy, x_copy + f / k_vc


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
@pytest.mark.parametrize("scheme", ["traditional", "averaged"])
def test_closed_form_steady_state_any_n(n, scheme):
    from haptic_coop.orchestrator.analysis import stability
    from haptic_coop.orchestrator.analysis.paper import settled_positions

    path = f"configs/three_users_{'trad' if scheme == 'traditional' else 'avg'}.yaml"
    cfg = resolved(load(path, [f"users={{count: {n}}}"]))
    # Twice the lightest stable SVO: well inside the stable region whatever N.
    cfg = variant(cfg, {"svo.mass_kg": 2 * stability.boundary(cfg, "svo.mass_kg").value})
    forces = [u["force_n"] for u in cfg["users"]]
    assert sum(forces) == pytest.approx(0.0, abs=1e-12)
    expected_copy, expected_device = closed_form(
        scheme,
        forces,
        [u["x0_m"] for u in cfg["users"]],
        cfg["coordination"]["stiffness"],
        cfg["coupling"]["stiffness"],
    )
    x_copy, duration, _ = settled_positions(cfg, tolerance_m=1e-12)
    trace = simulate({**cfg, "duration_s": duration})
    assert np.allclose(trace.x_copy[-1], expected_copy, rtol=0, atol=1e-10)
    assert np.allclose(trace.x_device[-1], expected_device, rtol=0, atol=1e-10)
    assert delta(trace.x_copy[-1]) == pytest.approx(delta(expected_copy), rel=1e-6)
