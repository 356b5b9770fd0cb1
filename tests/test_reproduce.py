"""The paper's Tables I-III, reproduced (orchestrator reproduce), against the paper's numbers."""

import json
from pathlib import Path

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis.metrics import delta
from haptic_coop.orchestrator.analysis.paper import PAPER, json_shape

PAPER_JSON = Path(__file__).resolve().parents[2] / "shared" / "paper_tables.json"


pytestmark = pytest.mark.slow  # the paper's grid searches and long settling runs


@pytest.fixture(scope="module")
def result(reproduced):
    return reproduced


@pytest.mark.parametrize("scheme, mass", [("traditional", 0.142), ("averaged", 0.076)])
def test_table1_exact_at_the_paper_resolution(result, scheme, mass):
    row = result["table1"][scheme]
    assert row["min_mass_kg"] == pytest.approx(mass, abs=1e-12)
    # The grid value is the first 0.001 kg point above the exact boundary.
    assert mass - 0.001 < row["exact_min_mass_kg"] < mass
    assert np.max(np.abs(np.array(row["positions_final_m"]) - PAPER["table1"][scheme]["positions_final_m"])) < 2e-4


@pytest.mark.parametrize("scheme", ["traditional", "averaged"])
def test_table2_within_two_percent(result, scheme):
    row, paper = result["table2"][scheme], PAPER["table2"][scheme]
    assert row["max_stiffness_n_per_m"] == pytest.approx(paper["max_stiffness_n_per_m"], rel=0.02)
    assert row["max_stiffness_n_per_m"] <= row["exact_max_stiffness_n_per_m"] < row["max_stiffness_n_per_m"] + 100
    assert np.max(np.abs(np.array(row["positions_final_m"]) - paper["positions_final_m"])) < 2e-4


@pytest.mark.parametrize(
    "scheme, key, paper",
    [
        ("traditional", "delta_fixed_stiffness_m", 1.2e-3),
        ("averaged", "delta_fixed_stiffness_m", 2.3e-3),
        ("averaged", "delta_fixed_mass_m", 0.14e-3),
    ],
)
def test_table3_within_five_percent(result, scheme, key, paper):
    assert result["table3"][scheme][key] == pytest.approx(paper, rel=0.05)


def test_table3_traditional_fixed_mass_explained(result):
    # The paper's 0.047e-3 m is Δ of Table II's rounded positions; unrounded it is ~0.075e-3 m.
    assert delta(np.array([-0.025, -0.0251, -0.025])) == pytest.approx(0.047e-3, rel=0.01)
    assert result["details"]["traditional"]["delta_from_paper_table2_rounded_m"] == pytest.approx(0.047e-3, rel=0.01)
    ours = result["table3"]["traditional"]["delta_fixed_mass_m"]
    assert ours == pytest.approx(0.075e-3, rel=0.03)
    # Closed form: at rest the gap x_O1 - x_O2 = F_h1 / K_T, Δ = gap·√2/3.
    k_t = result["table2"]["traditional"]["max_stiffness_n_per_m"]
    assert ours == pytest.approx(5.0 / k_t * np.sqrt(2) / 3, rel=1e-4)  # residual Nyquist mode ~3e-9 m


def test_steady_states_settled(result):
    for scheme in ("traditional", "averaged"):
        assert max(result["details"][scheme]["last_change_m"]) < 1e-7


def test_paper_numbers_match_shared_json():
    if not PAPER_JSON.exists():
        pytest.skip("paper_tables.json not available")
    shared = json.loads(PAPER_JSON.read_text())
    for s in ("traditional", "averaged"):
        t1 = shared["table1_min_mass_at_stiffness_2000"][s]
        t2 = shared["table2_max_stiffness_at_mass_0_15"][s]
        t3 = shared["table3_delta_m"][s]
        # (the shared file says positions_m; this project's one name for them is positions_final_m)
        assert PAPER["table1"][s] == {"min_mass_kg": t1["min_mass_kg"], "positions_final_m": t1["positions_m"]}
        assert PAPER["table2"][s]["max_stiffness_n_per_m"] == t2["max_stiffness_n_per_m"]
        assert PAPER["table2"][s]["positions_final_m"] == t2["positions_m"]
        assert PAPER["table3"][s] == {
            "delta_fixed_stiffness_m": t3["fixed_stiffness"],
            "delta_fixed_mass_m": t3["fixed_mass"],
        }


def test_json_shape(result):
    shaped = json_shape(result)
    assert set(shaped) == {"table1", "table2", "table3"}
    for s in ("traditional", "averaged"):
        assert set(shaped["table1"][s]) == {"min_mass_kg", "exact_min_mass_kg", "positions_final_m"}
        assert set(shaped["table2"][s]) == {"max_stiffness_n_per_m", "exact_max_stiffness_n_per_m", "positions_final_m"}
        assert set(shaped["table3"][s]) == {"delta_fixed_stiffness_m", "delta_fixed_mass_m"}
        assert len(shaped["table1"][s]["positions_final_m"]) == 3


def test_cli_json_prints_the_shape(result, monkeypatch, capsys, tmp_path):
    """The command prints reproduce()'s tables, from any folder (the computation is the session's;
    .ci/run runs the installed command itself from an empty folder)."""
    from haptic_coop.orchestrator.cli import main as cli_main
    from haptic_coop.orchestrator.cli import reproduce as cli_reproduce

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli_reproduce, "reproduce", lambda *a, **k: result)
    assert cli_main.main(["reproduce", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data == json.loads(json.dumps(json_shape(result)))
    assert data["table1"]["traditional"]["min_mass_kg"] == pytest.approx(0.142)
    assert data["table2"]["averaged"]["max_stiffness_n_per_m"] == pytest.approx(34000)
