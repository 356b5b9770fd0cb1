"""Boundaries against N (scale), against delay (sweep), and the distributed boundary.

Fast checks of the eigen rows against independent truth (the time-domain reference
simulator, the scheme's gain structure, N = 2 where the schemes coincide), the one-line
errors, and one small process test: 3 real peers in lockstep bracket the boundary.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
from _runhelp import CONFIGS, config

from haptic_coop.orchestrator.analysis import scaling, stability, sweep
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.orchestrator.engine import distributed_stability as ds
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.divergence import first_divergence

SCALING = f"{CONFIGS}/scaling.yaml"


@pytest.fixture(scope="module")
def cfg():
    return config("scaling.yaml")


@pytest.fixture(scope="module")
def rows(cfg):
    """The paper's two schemes at every N the tests take, and every scheme at N = 3."""
    paper = ["traditional", "averaged"]
    made = scaling.scale_rows(cfg, [3]) + scaling.scale_rows(cfg, [2, 4, 6, 8], paper)
    return {(r.n, r.scheme): r for r in made}


def test_config_for_gives_the_papers_pattern(cfg):
    c = scaling.config_for(cfg, 3, "traditional")
    assert [u["force_n"] for u in c["users"]] == [5.0, -10.0, 5.0]
    assert [u["x0_m"] for u in c["users"]] == [-0.15, 0.15, -0.15]
    c4 = scaling.config_for(cfg, 4, "averaged")
    assert [u["force_n"] for u in c4["users"]] == [5.0, -5.0, 5.0, -5.0] and c4["scheme"] == "averaged"
    assert sum(u["force_n"] for u in scaling.config_for(cfg, 7)["users"]) == pytest.approx(0.0)


def test_two_users_schemes_coincide(rows):
    t, a = rows[(2, "traditional")], rows[(2, "averaged")]
    assert t.coordination_gain == a.coordination_gain == 1.0
    assert t.min_mass_kg == a.min_mass_kg and t.max_stiffness_n_per_m == a.max_stiffness_n_per_m


def test_paper_three_users(rows):
    # The paper's Table I/II grid values (0.142 traditional, 0.076 averaged) sit just above the exact boundary.
    assert 0.141 < rows[(3, "traditional")].min_mass_kg < 0.142
    assert 0.075 < rows[(3, "averaged")].min_mass_kg < 0.076


def test_copy_mass_against_n(rows):
    """Averaged: the minimum copy mass m_O/N does not grow with N; traditional: it grows (the gain is N-1)."""
    ns = [2, 3, 4, 6, 8]
    avg = [rows[(n, "averaged")].min_copy_mass_kg for n in ns]
    trad = [rows[(n, "traditional")].min_copy_mass_kg for n in ns]
    assert all(b <= a * 1.0001 for a, b in zip(avg, avg[1:], strict=False))  # non-increasing
    assert max(avg) / min(avg) < 2.0
    assert all(b > a for a, b in zip(trad, trad[1:], strict=False))
    assert trad[-1] / trad[0] > 3.0
    assert all(t >= a for t, a in zip(trad, avg, strict=False))


def test_traditional_equals_averaged_with_scaled_gains(cfg, rows):
    """S_1N at N is S_2N with K_T and B_T multiplied by N-1: an independent path to the same boundary."""
    c = scaling.config_for(cfg, 4, "averaged")
    c["coordination"] = {"stiffness": 3 * c["coordination"]["stiffness"], "damping": 3 * c["coordination"]["damping"]}
    assert stability.boundary(c, "svo.mass_kg").value == pytest.approx(rows[(4, "traditional")].min_mass_kg, rel=1e-5)


@pytest.mark.parametrize("n,scheme", [(2, "averaged"), (3, "traditional"), (3, "averaged"), (6, "averaged")])
def test_min_mass_against_reference_simulation(cfg, rows, n, scheme):
    """The time-domain reference simulator (not the eigenvalues) agrees at ±1 % of the minimum mass."""
    m = rows[(n, scheme)].min_mass_kg
    c = scaling.config_for(cfg, n, scheme)
    assert stability.simulate_stable(variant(c, {"svo.mass_kg": m * 1.01}), duration_s=1.0)
    assert not stability.simulate_stable(variant(c, {"svo.mass_kg": m * 0.99}), duration_s=1.0)


def test_rows_equal_stability_boundary(cfg, rows):
    for (n, scheme), r in rows.items():
        if n != 3:  # every scheme at one size: the rows of the other sizes come from the same code
            continue
        c = scaling.config_for(cfg, n, scheme)
        assert r.min_mass_kg == stability.boundary(c, "svo.mass_kg").value
        server = getattr(schemes.get(scheme), "servers", 0)  # the one object is the server's, whole
        assert r.min_copy_mass_kg == (r.min_mass_kg if server else r.min_mass_kg / n)
        assert r.stiffness_key == ("coupling.stiffness" if server else "coordination.stiffness")
        if r.stiffness_case == "bounded":
            assert r.max_stiffness_n_per_m == stability.boundary(c, r.stiffness_key).value


def test_no_stable_stiffness_case(cfg, rows):
    r = rows[(4, "traditional")]  # m_O = 0.15 kg < 0.246 kg: unstable at every K_T
    assert r.max_stiffness_n_per_m is None and r.stiffness_case == "none_stable" and not r.stable
    c = scaling.config_for(cfg, 4, "traditional")
    assert not stability.is_stable(variant(c, {"coordination.stiffness": 0.0}))
    heavy = variant(c, {"svo.mass_kg": 0.3})
    k, case, _, _ = scaling.stiffness_limit(heavy)
    assert case == "bounded" and stability.is_stable(variant(heavy, {"coordination.stiffness": k}))
    assert not stability.is_stable(variant(heavy, {"coordination.stiffness": k * 1.001}))


@pytest.mark.parametrize(
    "text,message",
    [
        ("1,3", "every N must be 2"),
        ("2,x", "expected integers"),
        ("", "expected"),
        ("5:2", "empty"),
        ("10001", "every N must be 2 … 10000, got 10001"),  # the analysis bound, not a run's
    ],
)
def test_bad_n_values(text, message):
    with pytest.raises(ConfigError, match=message):
        scaling.parse_n_values(text)


def test_n_values_and_schemes():
    assert scaling.parse_n_values("16,2,3:4,3") == [2, 3, 4, 16]
    assert scaling.parse_schemes("averaged,traditional") == ["averaged", "traditional"]
    with pytest.raises(ConfigError, match="--schemes"):
        scaling.parse_schemes("avg")


def test_scale_cli_json(cli):
    proc = cli("scale", SCALING, "--n", "2,3", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert [(r["n"], r["scheme"]) for r in out["rows"]] == [(n, s) for n in (2, 3) for s in schemes.names()]
    for r in out["rows"]:
        assert {"n", "scheme", "min_mass_kg", "min_copy_mass_kg", "max_stiffness_n_per_m", "stiffness_case"} <= set(r)
    assert out["mass_ratio_traditional_over_averaged"]["2"] == 1.0


def test_scale_cli_bad_n_is_one_line(cli):
    proc = cli("scale", SCALING, "--n", "1")
    assert proc.returncode == 2
    err = proc.stderr
    assert err.count("\n") == 1 and "--n" in err


def test_sweep_rows(cfg):
    rows = sweep.sweep_rows(cfg, [1, 2, 5], "svo.mass_kg")
    first = {r.scheme: r.boundary for r in rows if r.delay_ms == 1}
    assert first["traditional"] == scaling.scale_row(cfg, 3, "traditional").min_mass_kg
    assert first["averaged"] == scaling.scale_row(cfg, 3, "averaged").min_mass_kg
    assert [r.delay_steps for r in rows] == [d for d in (1, 2, 5) for _ in schemes.names()]
    for d in (2, 5):  # more delay: a heavier object is needed, with both schemes; traditional always the heavier
        at = {r.scheme: r.boundary for r in rows if r.delay_ms == d}
        assert at["averaged"] > first["averaged"] and at["traditional"] > at["averaged"]
    with pytest.raises(ConfigError, match="--delays"):
        sweep.parse_delays("5:1")
    assert sweep.parse_delays("1:3") == [1.0, 2.0, 3.0]


def test_stability_max_delay(cli):
    proc = cli("stability", f"{CONFIGS}/three_users_trad.yaml", "--vary", "network.delay_ms", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["boundary_steps"] == 1 and out["first_unstable_steps"] == 2  # Table: 0.15 kg needs ≤ 1 ms traditional


def _in_process(c):
    """A stand-in for orchestrator.engine.run.execute: the reference simulator (a lockstep run equals it)."""
    tr = simulate(c)
    return SimpleNamespace(
        summary={"error": None, "steps": tr.n_steps, "reference_max_error_m": 0.0, "wall_s": 0.0}, trace=tr
    )


@pytest.mark.parametrize("name", ["three_users_avg.yaml", "three_users_trad.yaml"])
@pytest.mark.parametrize("vary", ["svo.mass_kg", "coordination.stiffness"])
def test_distributed_bisection_logic(name, vary):
    c = config(name)
    b = ds.distributed_boundary(c, vary, runner=_in_process)
    assert b.value is not None and abs(b.relative_difference) < 0.005
    good, bad = b.bracket
    assert abs(good - bad) <= ds.RESOLUTION * max(good, bad)
    assert len(b.runs) <= 10


def test_overflow_guard_shortens_only_unstable_runs(cfg):
    c = scaling.config_for(cfg, 16, "averaged")  # ρ ≈ 3.2 at 0.15 kg
    assert ds.safe_steps(c, 2000) < 2000
    assert ds.safe_steps(variant(c, {"svo.mass_kg": 1.0}), 2000) == 2000


@pytest.mark.processes
def test_three_real_peers_bracket_the_boundary(cfg):
    """Lockstep runs of 3 real peer processes: stable at +2 %, unstable at -2 % of the exact minimum mass."""
    c = scaling.config_for(cfg, 3, "averaged")
    m = stability.boundary(c, "svo.mass_kg").value
    above = ds.verdict(c, "svo.mass_kg", m * 1.02, duration_s=1.0)
    below = ds.verdict(c, "svo.mass_kg", m * 0.98, duration_s=1.0)
    assert above.stable and not below.stable
    assert above.reference_max_error_m <= 1e-12 and below.reference_max_error_m <= 1e-12
    assert above.steps == 1000
    # the unstable run stops where its copies pass 10⁶ m (peer.model.divergence), as the model's do
    run_below = ds.run_config(c, "svo.mass_kg", m * 0.98, 1.0)
    ref = simulate(run_below)
    assert below.steps == first_divergence(ref.x_device, ref.x_copy, ref.live) < ref.n_steps


def test_stiffness_cases_cap_and_zero(cfg, monkeypatch):
    """The two rare cases, forced: no crossing found while stable (cap), and stable only at K_T = 0."""
    c = scaling.config_for(cfg, 3, "averaged")
    none = stability.Boundary("coordination.stiffness", "eigen", None, "below", None, 1e-6, 1)
    monkeypatch.setattr(scaling.stability, "boundary", lambda *a, **k: none)
    monkeypatch.setattr(scaling.stability, "is_stable", lambda c: True)
    k, case, _, _ = scaling.stiffness_limit(c)
    assert (k, case) == (scaling.STIFFNESS_CAP_N_PER_M, "stable_to_cap")
    monkeypatch.setattr(scaling.stability, "is_stable", lambda c: c["coordination"]["stiffness"] == 0.0)
    k, case, _, _ = scaling.stiffness_limit(c)
    assert (k, case) == (0.0, "only_zero")


def test_cpu_fraction_interpolates_over_the_loop_span():
    from haptic_coop.orchestrator.engine.scale import CpuSampler

    s = CpuSampler(interval_s=0.1)
    s.samples[0] = [(100.0 + 0.1 * k, 0.5 + (0.03 * k if k >= 10 else 0.0)) for k in range(60)]  # busy 30 % from t=101
    assert s.cpu_fraction(0, 101.0, 105.0) == pytest.approx(0.3)
    assert s.cpu_fraction(0, 101.0, 200.0) == pytest.approx(0.3)  # clipped to the samples
    assert s.cpu_fraction(1, 101.0, 105.0) is None


def test_distributed_bracket_failure_is_reported():
    c = config("three_users_avg.yaml")
    heavy = variant(stability.excited(c), {"svo.mass_kg": 1.0})
    always_stable = lambda run_cfg: _in_process({**heavy, "duration_s": run_cfg["duration_s"]})  # noqa: E731
    b = ds.distributed_boundary(c, "svo.mass_kg", runner=always_stable)
    assert b.value is None and "no unstable run" in b.note
    assert len(b.runs) == 1 + ds.MAX_WIDENINGS + 1


def test_failed_run_raises_one_line():
    c = config("three_users_avg.yaml")
    broken = lambda run_cfg: SimpleNamespace(summary={"error": "peers [2] never joined"}, trace=None)  # noqa: E731
    with pytest.raises(ds.DistributedError, match="never joined"):
        ds.verdict(c, "svo.mass_kg", 0.1, runner=broken)
