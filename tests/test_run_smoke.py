"""CI smoke test: 3 real peer processes over Zenoh on 127.0.0.1, realtime 1 kHz, 2 s."""

from __future__ import annotations

import json

import pytest
from _runhelp import assert_no_peer_left, config

from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.orchestrator.report.run_files import write_outputs

pytestmark = pytest.mark.processes


def test_three_peers_realtime(tmp_path):
    cfg = config("three_users_avg.yaml", "clock=realtime", "duration_s=2.0")
    res = execute(cfg, log_dir=tmp_path / "logs", join_timeout_s=30)
    s = res.summary
    assert s["error"] is None and not s["interrupted"], s["error"]
    assert s["steps"] == 2000
    assert s["stable"] is True
    assert s["delta_final_m"] == pytest.approx(s["delta_reference_final_m"], rel=0.05)
    assert s["replay_max_error_m"] <= 1e-9
    if s["used_step_differences"] == 0:  # no message was late: the seeded reference exactly
        assert s["reference_max_error_m"] <= 1e-9
    assert [p["exit"] for p in s["peers"]] == [0, 0, 0]
    for p in s["peers"]:
        assert p["steps"] == 2000 and p["messages_sent"] == 2001
        assert p["lateness_us_p50"] is not None
    assert len(s["links"]) == 6 and all(link["sent"] > 1900 for link in s["links"])
    assert_no_peer_left(s)

    written = write_outputs(tmp_path / "out", res)
    assert written.ok and not written.failed
    names = {p.name for p in written.saved}
    assert {"summary.json", "trace.npz", "trace.csv"} <= names
    assert any(n.endswith(".png") for n in names)
    back = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert back["n_users"] == 3 and back["clock"] == "realtime"


def test_cli_run_json(tmp_path, cli):
    proc = cli(
        "run",
        "configs/three_users_trad.yaml",
        "--clock",
        "lockstep",
        "--out",
        tmp_path / "out",
        "--json",
        "--no-plots",
        "--set",
        "duration_s=0.5",
        cwd=tmp_path,
    )  # a shipped config, from another folder
    out = json.loads(proc.stdout)
    assert proc.returncode == 0, proc.stderr
    assert out["clock"] == "lockstep" and out["steps"] == 500
    assert out["reference_max_error_m"] == 0.0
    assert (tmp_path / "out" / "summary.json").exists()


def test_bad_config_exits_2(tmp_path, cli):
    proc = cli("run", tmp_path / "missing.yaml")
    assert proc.returncode == 2
    assert "no such config file" in proc.stderr and "Traceback" not in proc.stderr
