"""Pre-flight: ``run`` refuses a config the exact analysis finds unstable, before any process starts,
naming ρ and the nearest boundary; a realtime run that asks this machine for more cores than it
has is warned about; ``--allow-unstable`` runs it anyway."""

from __future__ import annotations

import numpy as np
import pytest

import haptic_coop as hc
from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.preflight import preflight
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.engine import host

CFG = "configs/three_users_avg.yaml"


def cfg_of(*overrides: str) -> dict:
    return resolved(load(CFG, list(overrides)))


def test_a_stable_config_passes_and_an_unstable_one_names_its_nearest_boundary():
    assert preflight(cfg_of()).stable is True
    forty = cfg_of("users={count: 40}")
    check = preflight(forty)
    assert check.stable is False
    # ρ is the full matrix's (one dense solve of all 40 sites: far above 1, the translation's 1 does not matter)
    full = np.linalg.eigvals(stability.state_matrix(forty, list(range(40))))
    assert check.spectral_radius == pytest.approx(float(np.max(np.abs(full))), rel=1e-9)
    assert check.key == "svo.mass_kg" and check.stable_side == "above"
    assert check.boundary == pytest.approx(stability.boundary(forty, "svo.mass_kg").value, rel=1e-12)
    assert check.boundary == pytest.approx(0.735, abs=5e-4)  # issue 23's number
    assert "svo.mass_kg = 0.15 kg must be at least 0.73" in check.line()


def test_the_nearest_key_is_the_smallest_factor_away():
    base = cfg_of()
    k_max = stability.boundary(base, "coordination.stiffness").value
    assert k_max is not None
    check = preflight(cfg_of(f"coordination.stiffness={k_max * 1.01}"))  # 1 % too stiff, the mass far from its edge
    assert check.stable is False and check.key == "coordination.stiffness" and check.stable_side == "below"
    assert check.boundary == pytest.approx(k_max, rel=1e-5)
    assert "must be at most" in check.line()


def test_the_command_refuses_in_one_line_and_starts_nothing(cli, tmp_path):
    out = tmp_path / "run"
    proc = cli("run", CFG, "--set", "users={count: 40}", "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("orchestrator run: error: the config is unstable (ρ = 9.23")
    assert "svo.mass_kg" in lines[0] and "--allow-unstable" in lines[0]
    assert not out.exists()  # refused before the run's folder was made


def test_the_api_raises_unstable_config():
    with pytest.raises(hc.UnstableConfig, match="the config is unstable") as info:
        hc.run(cfg_of("users={count: 40}"), clock="lockstep")
    assert isinstance(info.value, hc.ConfigError) and info.value.preflight.key == "svo.mass_kg"


def test_realtime_demand_beyond_the_cores_is_warned_about(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    # 0.23 + 0.046 (N − 1) cores a peer: 4 peers 1.47 cores, 5 peers 2.07
    assert host.realtime_demand_cores(n_here=4, n=4, rate_hz=1000.0) == pytest.approx(1.472)
    assert host.capacity_warning(cfg_of("users={count: 4}")) is None
    line = host.capacity_warning(cfg_of("users={count: 5}"))
    assert line is not None and "5 realtime peers here need about 2.1 cores" in line and "lockstep" in line
    assert host.capacity_warning(cfg_of("users={count: 5}", "clock=lockstep")) is None
    assert host.capacity_warning(cfg_of("users={count: 8}", "rate_hz=200")) is None  # 0.2 × 8 × 0.552 cores
