"""The shipped scenario configs through the commands: simulate (files, membership in the summary),
stability (per-phase verdicts), and bad scenario input (one line, exit 2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from haptic_coop.orchestrator.report.traces import csv_header, read_npz


def test_simulate_membership_scenario(tmp_path, cli):
    out = tmp_path / "run"
    proc = cli("simulate", "scenario_membership.yaml", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["positions_final_m"][0] is None and all(x is not None for x in s["positions_final_m"][1:])
    events = [(e["user"], e["what"], e["step"]) for e in s["membership"]["events"]]
    assert events == [(3, "join", 1000), (0, "leave", 2500)]
    assert [p["n_live"] for p in s["membership"]["phases"]] == [3, 4, 3]
    assert s["stable_eigen"] and s["stable"]
    # after the leave the three left balance again: the averaged gaps (N−1) F_i / (N K_T)
    x = np.array(s["positions_final_m"][1:])
    assert x - x.mean() == pytest.approx(np.array([-10.0, 4.0, 6.0]) * 2 / 6000, abs=1e-9)
    tr = read_npz(out / "trace.npz")
    assert tr["live"][:, 0].sum() == 2501 and tr["live"][:, 3].sum() == 3001
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    assert header == csv_header(4) and "live_3" in header and "f_human_0_N" in header and "v_copy_3_m_s" in header
    assert (out / "positions.png").read_bytes()[:4] == b"\x89PNG"


def test_simulate_forces_scenario(tmp_path, cli):
    proc = cli("simulate", "scenario_forces.yaml", "--out", str(tmp_path / "r"), "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["stable_eigen"] and s["stable"] and "eigenvalues" in s["stable_basis"]
    tr = read_npz(tmp_path / "r" / "trace.npz")
    assert tr["f_human"][1500, 0] == 5.0 and tr["f_human"][1501, 0] == 9.0  # the step, felt from update 1501


def test_stability_reports_every_phase(cli):
    proc = cli("stability", "scenario_membership.yaml", "--vary", "svo.mass_kg", "--json")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert [p["live"] for p in r["phases"]] == [[0, 1, 2], [0, 1, 2, 3], [1, 2, 3]]
    assert r["spectral_radius"] == max(p["spectral_radius"] for p in r["phases"])
    # the most restrictive phase (four users) sets the boundary: the averaged N = 4 minimum mass
    assert r["boundary"] == pytest.approx(0.0910, abs=5e-4)
    table = cli("stability", "scenario_membership.yaml", "--vary", "svo.mass_kg")
    assert table.returncode == 0 and "membership phases" in table.stdout


@pytest.mark.parametrize(
    "override, message",
    [
        (["users[3].join_s=9"], "users[3].join_s: must be < duration_s (4), got 9"),
        (["users[0].leave_s=0.5"], None),
        (["users[0].force.kind=wobble"], "users[0].force: kind: must be one of"),
        (["users[1].join_s=0.5", "users[2].join_s=0.7"], "users: at least 2 users must be present at step 0"),
        (["users[2].hand.target.end_s=5"], "users[2].hand.target.end_s: must be <= duration_s (4), got 5"),
    ],
)
def test_bad_scenario_input_is_one_line(cli, override, message):
    base = "scenario_forces.yaml" if "force" in override[0] or "hand" in override[0] else "scenario_membership.yaml"
    proc = cli("simulate", base, *(a for o in override for a in ("--set", o)))
    if message is None:  # a valid change
        assert proc.returncode == 0, proc.stderr
        return
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
