"""The model's commands and writers: simulate --out (summary, traces, figures), stability --json (eigen)."""

import json
from pathlib import Path

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis.reference import Trace, simulate
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.report.traces import csv_header, read_npz, write_traces

ROOT = Path(__file__).resolve().parents[1]


def test_write_traces_round_trip(tmp_path):
    trace = simulate(resolved(load(ROOT / "configs/three_users_avg.yaml", ["duration_s=0.05", "users={count: 4}"])))
    npz, csv = write_traces(tmp_path, trace)
    back = Trace(**read_npz(npz))
    for name, arr in trace.arrays().items():
        assert np.array_equal(arr, back.arrays()[name]), name
    header = csv.read_text().splitlines()[0].split(",")
    assert header == csv_header(4) and header[:3] == ["t_s", "x_device_0_m", "v_device_0_m_s"]
    table = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert table.shape == (trace.n_steps + 1, 1 + 8 * 4)  # 7 physical columns and live, per user
    assert np.array_equal(table[:, 0], trace.t_s)
    assert np.array_equal(table[:, 1 + 8 * 2 + 2], trace.x_copy[:, 2])  # x_copy_2_m, bit-exact (%.17g)
    assert np.array_equal(table[:, 1 + 8 * 3 + 5], trace.f_coordination[:, 3])
    assert np.array_equal(table[:, 1 + 8 * 3 + 6], trace.f_human[:, 3])
    assert np.array_equal(table[:, 1 + 8 * 3 + 7], np.ones(trace.n_steps + 1))  # live_3: present throughout


def test_simulate_cli_out(tmp_path, cli):
    out = tmp_path / "run"
    proc = cli("simulate", "configs/three_users_trad.yaml", "--set", "duration_s=1", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    for key in ("positions_final_m", "delta_final_m", "stable_eigen", "stable", "wall_s", "spectral_radius"):
        assert key in summary
    assert summary["stable_eigen"] and summary["stable"]
    for name in ("summary.json", "trace.npz", "trace.csv", "positions.png", "delta.png"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "positions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "summary.json").read_text())["config"]["scheme"] == "traditional"


def test_simulate_cli_no_plots_and_unstable(tmp_path, cli):
    out = tmp_path / "run"
    proc = cli(
        "simulate",
        "configs/three_users_trad.yaml",
        "--set",
        "network.delay_ms=2",
        "--out",
        str(out),
        "--no-plots",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert not summary["stable_eigen"] and not summary["stable"]
    assert not (out / "positions.png").exists() and (out / "trace.npz").exists()


@pytest.mark.parametrize(
    "vary, side, value", [("svo.mass_kg", "above", 0.0757561), ("coordination.stiffness", "below", 34006.49)]
)
def test_stability_cli_json(vary, side, value, cli):
    proc = cli("stability", "configs/three_users_avg.yaml", "--vary", vary, "--json")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert r["vary"] == vary and r["method"] == "eigen" and r["stable_side"] == side
    assert r["boundary"] == pytest.approx(value, rel=1e-5)
    assert r["stable"] is True and r["n_users"] == 3 and r["delay_steps"] == 1 and r["spectral_radius"] < 1
