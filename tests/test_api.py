"""The Python API (``import haptic_coop``) against the command line: the same configs give the same
JSON, the same one-line errors, the same trace columns; results are typed views of that JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import haptic_coop as hc
from haptic_coop.orchestrator.config import resolved


def _without(summary: dict, *keys: str) -> dict:
    return {k: v for k, v in summary.items() if k not in keys}


def test_the_package_exports_what_all_says():
    assert sorted(hc.__all__) == sorted([*hc._EXPORTS, "__version__"])
    for name in hc.__all__:
        assert getattr(hc, name) is not None
    assert dir(hc) == hc.__all__
    with pytest.raises(AttributeError, match="no attribute 'simulated'"):
        hc.simulated  # noqa: B018


def test_importing_the_package_loads_nothing_heavy():
    heavy = ("numpy", "pydantic", "zenoh", "matplotlib", "yaml", "rich", "haptic_coop.orchestrator")
    probe = f"import sys, haptic_coop; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_overrides_as_a_mapping_or_as_sets_give_one_config():
    by_map = hc.load_config(
        "three_users_avg", {"svo.mass_kg": 0.1, "users[1].force_n": -7, "network.delay_ms": np.int64(2)}
    )
    by_sets = hc.load_config(
        "configs/three_users_avg.yaml", ["svo.mass_kg=0.1", "users[1].force_n=-7", "network.delay_ms=2"]
    )
    assert resolved(by_map) == resolved(by_sets)
    assert (by_map.svo.mass_kg, by_map.users[1].force_n, by_map.network.delay_ms) == (0.1, -7, 2)
    derived = hc.load_config(by_map, {"svo.mass_kg": np.float64(0.2)})  # from a Config: the rest is kept
    assert derived.svo.mass_kg == 0.2 and resolved(derived)["users"] == resolved(by_map)["users"]
    assert resolved(hc.load_config(resolved(by_map))) == resolved(by_map)  # from a resolved dict


@pytest.mark.parametrize(
    "key, value, text",
    [
        ("svo.mass_kg", -1, "-1"),
        ("svo.mass_kg", "heavy", "heavy"),
        ("sheme", "averaged", "averaged"),
        ("network.loss", 150, "150"),
        ("users[7].force_n", 1, "1"),
    ],
)
def test_a_bad_override_is_the_clis_one_line_error(cli, key, value, text):
    with pytest.raises(hc.ConfigError) as caught:
        hc.load_config("three_users_avg", {key: value})
    proc = cli("config", "three_users_avg.yaml", "--set", f"{key}={text}")
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"orchestrator config: error: {caught.value}"
    assert "\n" not in str(caught.value) and key.split("[")[0].split(".")[0] in str(caught.value)


def test_a_single_string_is_not_a_list_of_overrides():
    with pytest.raises(hc.ConfigError, match="overrides: a mapping"):
        hc.load_config("three_users_avg", "svo.mass_kg=0.1")


def test_simulate_is_the_clis_simulate(cli, tmp_path):
    res = hc.simulate("three_users_avg", out=tmp_path / "api")
    proc = cli("simulate", "three_users_avg.yaml", "--out", tmp_path / "cli", "--json")
    assert proc.returncode == 0, proc.stderr
    assert _without(res.summary, "wall_s", "files", "config") == _without(json.loads(proc.stdout), "wall_s", "files")
    saved = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert res.summary["config"] == saved["config"] == res.config
    assert json.loads((tmp_path / "api" / "summary.json").read_text()).keys() == saved.keys()
    # the README's steady state of the paper's S_23 (gap F_h1/K_T between the copies)
    np.testing.assert_allclose(res.positions_final_m, [-0.02333, -0.02833, -0.02333], atol=1e-5)
    assert res.positions_final_m.tolist() == res.summary["positions_final_m"]
    assert res.delta_final_m == res.summary["delta_final_m"] and res.stable is True


def test_the_trace_is_trace_csv_column_for_column(tmp_path):
    res = hc.simulate("three_users_trad", out=tmp_path)
    with open(tmp_path / "trace.csv") as f:
        header = f.readline().strip().split(",")
    table = np.loadtxt(tmp_path / "trace.csv", delimiter=",", skiprows=1)
    assert list(res.trace) == header and header[:4] == ["t_s", "x_device_0_m", "v_device_0_m_s", "x_copy_0_m"]
    for j, name in enumerate(header):
        np.testing.assert_array_equal(res.trace[name], table[:, j], err_msg=name)
    assert res.trace["x_copy_2_m"][-1] == res.summary["positions_final_m"][2]
    frame = res.to_pandas()
    assert list(frame.columns) == header and len(frame) == res.summary["steps"] + 1


def test_a_user_not_live_at_the_end_is_nan():
    res = hc.simulate("scenario_membership")
    live = [x is not None for x in res.summary["positions_final_m"]]
    assert not all(live)
    assert np.isnan(res.positions_final_m).tolist() == [not x for x in live]


@pytest.mark.parametrize(
    "name, vary, args",
    [
        ("three_users_trad", "svo.mass_kg", []),
        ("three_users_avg", "coordination.stiffness", ["--set", "svo.mass_kg=0.15"]),
        ("three_users_avg", "network.delay_ms", ["--set", "svo.mass_kg=0.08"]),
    ],
)
def test_stability_is_the_clis_stability(cli, name, vary, args):
    overrides = [a for a in args if a != "--set"]
    b = hc.stability(hc.load_config(name, overrides), vary)
    proc = cli("stability", f"{name}.yaml", "--vary", vary, *args, "--json")
    assert proc.returncode == 0, proc.stderr
    assert _without(b.summary, "wall_s") == _without(json.loads(proc.stdout), "wall_s")
    assert b.value == b.summary["boundary"] and b.vary == vary


def test_the_exact_table_i_boundaries():
    """The README's exact minimum masses at K_T = 2000 N/m (the paper's grid gives 0.142 / 0.076 kg)."""
    assert hc.stability("three_users_trad", "svo.mass_kg").value == pytest.approx(0.1410, abs=5e-5)
    assert hc.stability("three_users_avg", "svo.mass_kg").value == pytest.approx(0.0758, abs=5e-5)


def test_sweep_is_the_clis_sweep(cli, tmp_path):
    vary = {"network.delay_ms": [1, 2], "scheme": "traditional,averaged"}
    res = hc.sweep("three_users_avg", vary, boundary="svo.mass_kg", jobs=1, out=tmp_path / "api")
    proc = cli(
        "sweep",
        "three_users_avg.yaml",
        *("--vary", "network.delay_ms=1,2", "--vary", "scheme=traditional,averaged"),
        *("--boundary", "svo.mass_kg", "--jobs", "1", "--json"),
    )
    assert proc.returncode == 0, proc.stderr
    assert _without(res.summary, "wall_s", "files") == _without(json.loads(proc.stdout), "wall_s")
    assert [(r["network.delay_ms"], r["scheme"]) for r in res.rows] == [
        (1, "traditional"),
        (1, "averaged"),
        (2, "traditional"),
        (2, "averaged"),
    ]
    frame = res.to_pandas()
    assert list(frame.columns) == res.columns and frame["boundary"].tolist() == res.column("boundary").tolist()
    assert json.loads((tmp_path / "api" / "sweep.json").read_text())["rows"] == res.rows


def test_sweep_refuses_bad_input_before_any_point():
    with pytest.raises(hc.ConfigError, match=r"jobs: must be a whole number >= 1, got 0"):
        hc.sweep("three_users_avg", {"svo.mass_kg": [0.1]}, jobs=0)
    with pytest.raises(hc.ConfigError, match=r"svo.mass_kg"):
        hc.sweep("three_users_avg", {"svo.mass_kg": [0.1, -1]})
    with pytest.raises(hc.ConfigError, match=r"vary\['svo.mass_kg'\]: no values"):
        hc.sweep("three_users_avg", {"svo.mass_kg": []})
    with pytest.raises(hc.ConfigError, match=r"--method"):
        hc.sweep("three_users_avg", {"svo.mass_kg": [0.1]}, method="exact")


def test_a_point_that_fails_is_reported_on_its_row(monkeypatch):
    from haptic_coop.orchestrator.engine import executors

    real = executors.evaluate_point

    def failing(point):
        if point.config["svo"]["mass_kg"] == 0.2:
            raise ValueError("no such luck")
        return real(point)

    monkeypatch.setattr(executors, "evaluate_point", failing)
    res = hc.sweep("three_users_avg", {"svo.mass_kg": [0.1, 0.2, 0.3]}, jobs=1)
    assert [r["svo.mass_kg"] for r in res.failed] == [0.2]
    assert res.failed[0] == {"svo.mass_kg": 0.2, "point_error": "ValueError: no such luck"}
    assert res.summary["n_failed"] == 1 and res.rows[0]["stable"] is True and res.rows[2]["stable"] is True


@pytest.mark.processes
def test_a_run_that_fails_raises_with_its_result():
    """Peers that cannot start (their interpreter exits at once): the CLI's exit 1 is RunNotMade."""
    cfg = hc.load_config("three_users_avg", {"duration_s": 0.2})
    with pytest.raises(hc.RunFailed) as caught:
        hc.run(cfg, clock="lockstep", hosts=[{"launch": "local", "python": "/bin/false"}] * 3)
    err = caught.value
    assert isinstance(err, hc.RunNotMade) and err.exit_status == 1 and "did not start" in str(err)
    assert err.result.summary["exit_status"] == 1 and err.result.trace == {}


@pytest.mark.processes
def test_run_is_the_clis_run_and_the_models(cli, tmp_path):
    cfg = hc.load_config("three_users_avg", {"duration_s": 0.5})
    said: list[str] = []
    res = hc.run(cfg, clock="lockstep", out=tmp_path / "api", announce=said.append)
    endpoints = ", ".join(res.summary["orchestrator_endpoints"])
    assert said == [f"run {res.summary['run_id']}: orchestrator on {endpoints}; credentials {tmp_path}/api/credentials"]
    proc = cli("run", "three_users_avg.yaml", "--set", "duration_s=0.5", "--clock", "lockstep", "--json", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert res.summary.keys() == json.loads(proc.stdout).keys()
    assert res.exit_status == 0 and res.summary["reference_max_error_m"] == 0.0 and res.health["verdict"] == "ok"
    model = hc.simulate(hc.load_config(cfg, {"clock": "lockstep"}))
    for name in ("x_copy_0_m", "x_copy_1_m", "x_device_2_m", "f_coordination_1_N"):
        np.testing.assert_array_equal(res.trace[name], model.trace[name], err_msg=name)
    assert (tmp_path / "api" / "summary.json").exists() and (tmp_path / "api" / "trace.csv").exists()


@pytest.mark.processes
def test_an_interrupted_run_raises_with_what_was_collected():
    """A KeyboardInterrupt inside the run (here from its progress callback, as a Ctrl-C would land):
    the peers are stopped, Interrupted carries the partial result."""
    calls = []

    def interrupt(statuses: dict) -> None:
        calls.append(statuses)
        if any((s.get("step") or 0) > 200 for s in statuses.values()):
            raise KeyboardInterrupt

    with pytest.raises(hc.Interrupted) as caught:
        hc.run(hc.load_config("three_users_avg", {"duration_s": 30}), clock="realtime", on_progress=interrupt)
    s = caught.value.result.summary
    assert isinstance(caught.value, KeyboardInterrupt) and caught.value.exit_status == 130
    assert s["interrupted"] is True and s["exit_status"] == 130 and 0 < s["steps"] < 30_000
