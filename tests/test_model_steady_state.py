"""The model against closed-form truth: the force balance at rest and the conserved Σ b·x."""
import numpy as np
import pytest

from orchestrator.config import load, resolved
from orchestrator.metrics import delta
from orchestrator.reference import simulate


@pytest.mark.parametrize("path, gap", [
    # At rest F_T,i = F_h,i. Traditional: K_T (2x1 - x2 - x3) = F1 → x1 - x2 = F1/K_T.
    ("configs/three_users_trad.yaml", 5.0 / 2000.0),
    # Averaged: K_T (x1 - (x2 + x3)/2) = F1 → x1 - x2 = 2 F1/K_T.
    ("configs/three_users_avg.yaml", 2 * 5.0 / 2000.0),
])
def test_steady_state_gap_and_mean(path, gap):
    cfg = resolved(load(path, ["duration_s=5"]))
    x = simulate(cfg).x_copy[-1]
    assert x[0] - x[1] == pytest.approx(gap, rel=1e-6)
    assert x[2] == pytest.approx(x[0], abs=1e-12)
    # With Td = one step, Σ_i F_T,i = 0 at every update, so Σ (m v + b x) is conserved
    # exactly; at rest 5 Σ x_HD + 5 Σ x_O = 5·(-0.15) and Σ x_HD = Σ x_O: mean = -0.025 m.
    assert x.mean() == pytest.approx(-0.025, abs=1e-12)
    assert delta(x) == pytest.approx(gap * np.sqrt(2) / 3, rel=1e-6)
