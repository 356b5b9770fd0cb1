"""What a user sees: sweeps over any key, the resolved config, bad output folders refused before any
work, tables that stay whole when piped, help for every option."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.sweep import parse_spec, parse_varies
from haptic_coop.orchestrator.config import ConfigError, load, resolved, variant

CFG = "configs/three_users_avg.yaml"


def test_parse_spec_ranges_and_lists():
    assert parse_spec("k", "500:4000:500") == [500, 1000, 1500, 2000, 2500, 3000, 3500, 4000]
    assert parse_spec("k", "1:4") == [1, 2, 3, 4]  # not YAML's sexagesimal 1:4 = 64
    assert parse_spec("k", "0.05:0.2:0.05") == [0.05, 0.1, 0.15, 0.2]
    assert parse_spec("k", "1,2.5,5") == [1, 2.5, 5]
    assert parse_spec("scheme", "traditional,averaged") == ["traditional", "averaged"]
    for bad in ("5:1", "1:2:0", "a:b", "", "0.1:0.2"):  # the last: no step, and step 1 would give one point
        with pytest.raises(ConfigError):
            parse_spec("k", bad)
    with pytest.raises(ConfigError, match="given twice"):
        parse_varies(["a=1", "a=2"])


def test_grid_sweep_eigen_matches_the_stability_module(cli, tmp_path):
    out = tmp_path / "sw"
    proc = cli(
        "sweep",
        CFG,
        "--vary",
        "coordination.stiffness=500:4000:500",
        "--vary",
        "network.delay_ms=1,2,5",
        "--out",
        out,
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["n_points"] == 24 and result["keys"] == ["coordination.stiffness", "network.delay_ms"]
    base = resolved(load(CFG))
    for row in result["rows"][::7]:  # an independent evaluation of a few points
        c = variant(
            base, {"coordination.stiffness": row["coordination.stiffness"], "network.delay_ms": row["network.delay_ms"]}
        )
        assert row["spectral_radius"] == pytest.approx(stability.spectral_radius(c), rel=1e-12)
        assert row["delay_steps"] == row["network.delay_ms"]
    assert {p.name for p in out.iterdir()} >= {"sweep.json", "sweep.csv", "sweep.png"}
    assert (out / "sweep.csv").read_text().splitlines()[0].startswith("coordination.stiffness,network.delay_ms,")


def test_grid_sweep_boundary_and_unknown_key(cli):
    proc = cli("sweep", CFG, "--vary", "scheme=traditional,averaged", "--boundary", "svo.mass_kg", "--json")
    assert proc.returncode == 0, proc.stderr
    rows = {r["scheme"]: r["boundary"] for r in json.loads(proc.stdout)["rows"]}
    assert rows["traditional"] == pytest.approx(0.14101, rel=1e-4)  # Table I, exact
    assert rows["averaged"] == pytest.approx(0.07576, rel=1e-4)
    proc = cli("sweep", CFG, "--vary", "svo.masss_kg=1,2")
    assert proc.returncode == 2 and "svo.masss_kg" in proc.stderr and proc.stderr.count("\n") == 1


def test_grid_sweep_simulate_gives_the_steady_gap(cli):
    # Traditional scheme, N = 3, pushes +5, -10, +5 N: at rest copy 1's coordination force 2 K_T (x_1 - x_0)
    # balances its user's -10 N, so the gap is 5 N / K_T and Δ (eq. 16) = gap·√2/3.
    proc = cli(
        "sweep",
        "configs/three_users_trad.yaml",
        "--vary",
        "coordination.stiffness=2000,4000",
        "--method",
        "simulate",
        "--set",
        "duration_s=10",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    for row in json.loads(proc.stdout)["rows"]:
        gap = 5.0 / row["coordination.stiffness"]
        assert row["delta_final_m"] == pytest.approx(gap * 2**0.5 / 3, rel=1e-3)


def test_config_command_prints_the_resolved_config(cli, tmp_path):
    proc = cli("config", "three_users_avg.yaml", "--set", "users={count: 5}", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    cfg = json.loads(proc.stdout)
    assert len(cfg["users"]) == 5 and cfg["svo"]["mass_kg"] == 0.15
    assert cli("config", "--list").stdout.count(".yaml") >= 3
    bad = cli("config", CFG, "--set", "svo.mass_kg=-1")
    assert bad.returncode == 2 and "svo.mass_kg" in bad.stderr


@pytest.mark.parametrize(
    "command",
    [
        ["simulate", CFG],
        ["sweep", CFG, "--vary", "scheme=averaged"],
        ["scale", "configs/scaling.yaml", "--n", "2"],
        ["run", CFG],
    ],
)
def test_bad_out_is_refused_before_any_work(cli, tmp_path, command):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for out in (a_file, a_file / "under", "/proc/haptic-out"):
        proc = cli(*command, "--out", out, timeout=60)
        assert proc.returncode == 2, (out, proc.stderr)
        assert proc.stderr.count("\n") == 1 and "--out" in proc.stderr and "Traceback" not in proc.stderr


def test_a_bad_figures_folder_is_named_as_figures(cli, tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    proc = cli("reproduce", "--figures", a_file)
    assert proc.returncode == 2 and proc.stderr.startswith(f"orchestrator reproduce: error: --figures {a_file}:")


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a read-only tmpfs needs root")
def test_read_only_out_is_refused(cli, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)]).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        proc = cli("simulate", CFG, "--out", ro / "x")
        assert proc.returncode == 2 and "cannot write there" in proc.stderr, proc.stderr
    finally:
        subprocess.run(["umount", str(ro)])


def test_piped_tables_are_whole(cli):
    proc = cli("scale", "configs/scaling.yaml", "--n", "2,3")  # stdout is a pipe here
    assert proc.returncode == 0
    lines = [line for line in proc.stdout.splitlines() if line.startswith("|")]
    assert lines and "traditional" in proc.stdout and "…" not in proc.stdout
    assert len({line.count("|") for line in lines}) == 1  # every row has every column


def test_every_option_has_help():
    import argparse

    from haptic_coop.orchestrator.cli.main import (
        build_parser,  # the test may look at the parser; nothing else imports the CLI
    )

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        for action in p._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"{name} {action.option_strings} has no help"


def test_reproduce_rejects_options_it_does_not_use(cli):
    proc = cli("reproduce", "--set", "svo.mass_kg=0.2")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


def _in_a_terminal(*args: str, timeout: float = 120) -> str:
    """Run ``python -m orchestrator ARGS`` with stdout and stderr on a pseudo-terminal; everything it wrote."""
    import pty
    import select
    import sys
    import time

    from conftest import ROOT

    leader, follower = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "haptic_coop.orchestrator", *args],
        stdout=follower,
        stderr=follower,
        stdin=subprocess.DEVNULL,
        cwd=ROOT,
        env={**os.environ, "COLUMNS": "120"},
    )
    os.close(follower)
    out, deadline = b"", time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([leader], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    proc.wait(10)
    os.close(leader)
    return out.decode(errors="replace")


def test_progress_shows_in_a_terminal_and_not_when_piped(cli):
    args = ("sweep", CFG, "--vary", "svo.mass_kg=0.05:0.3:0.01", "--method", "simulate")
    assert "sweep (simulate)" in _in_a_terminal(*args)
    piped = cli(*args)
    assert piped.returncode == 0 and "sweep (simulate)" not in piped.stderr + piped.stdout


def test_compare_and_plot_saved_runs(cli, tmp_path):
    for name, cfg in (("avg", "configs/three_users_avg.yaml"), ("trad", "configs/three_users_trad.yaml")):
        proc = cli("simulate", cfg, "--set", "duration_s=1", "--out", tmp_path / name, "--quiet")
        assert proc.returncode == 0, proc.stderr
    proc = cli("compare", tmp_path / "avg", tmp_path / "trad", "--out", tmp_path / "cmp", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    by = {r["scheme"]: r for r in result["runs"]}
    assert [r["run"] for r in result["runs"]] == ["scheme=averaged", "scheme=traditional"]  # what differs
    # the table's numbers are the runs' own summaries, read back
    for name, scheme in (("avg", "averaged"), ("trad", "traditional")):
        s = json.loads((tmp_path / name / "summary.json").read_text())
        assert by[scheme]["delta_final_m"] == s["delta_final_m"]
        assert by[scheme]["positions_final_m"] == s["positions_final_m"]
    assert {p.name for p in (tmp_path / "cmp").iterdir()} == {"compare_positions.png", "compare_delta.png"}
    proc = cli("plot", tmp_path / "avg", "--out", tmp_path / "again", "--quiet")
    assert proc.returncode == 0 and {p.name for p in (tmp_path / "again").iterdir()} == {"positions.png", "delta.png"}
    bad = cli("compare", tmp_path / "avg", tmp_path / "nothing")
    assert bad.returncode == 2 and "not a run folder" in bad.stderr


def test_live_snapshot_rows_and_delta():
    from haptic_coop.orchestrator.report.live import snapshot

    def status(step, x, **over):
        return {"phase": "running", "step": step, "n_steps": 1000, "misses": 5, "x_copy": x, "v_copy": 0.0, **over}

    # x_O = 0, 0, 3 mm: mean 1 mm, Δ = sqrt((1 + 1 + 4) / 3) mm = sqrt(2) mm (eq. 16, 1/N)
    snap = snapshot({0: status(100, 0.0), 1: status(200, 0.0), 2: status(250, 0.003)}, 3, realtime=True)
    assert snap.delta_m == pytest.approx(2**0.5 * 1e-3, rel=1e-12) and snap.live == 3
    assert [r.user for r in snap.rows] == [0, 1, 2] and snap.step_min == 100 and snap.n_steps == 1000
    assert [r.miss_rate for r in snap.rows] == [0.05, 0.025, 0.02]  # misses / updates done
    assert snapshot({0: status(100, 0.0)}, 3, realtime=False).rows[0].miss_rate is None  # lockstep: no deadlines
    # left out of Δ: no state (not joined), a failed loop, a peer a survivor reported gone; a row each all the same
    snap = snapshot(
        {
            0: status(9, 0.0, gone=[3]),
            1: status(9, 0.002),
            2: status(9, None),
            3: status(9, 5.0),
            4: status(9, 7.0, phase="failed"),
        },
        6,
        realtime=False,
    )
    assert snap.delta_m == pytest.approx(1e-3) and snap.live == 2 and len(snap.rows) == 6
    assert snap.rows[5].phase is None and snap.step_min == 0  # user 5 has sent nothing yet
    assert snapshot({0: status(9, 0.0)}, 2, realtime=False).delta_m is None  # one copy: nothing to compare


def _plain(terminal_output: str) -> str:
    import re

    return re.sub(r"\x1b\[[0-9;?]*[a-zA-Z]", "", terminal_output)


@pytest.mark.processes
@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_live_view_of_a_run_in_a_terminal_and_not_when_piped(cli, tmp_path, clock):
    import re

    args = ("run", CFG, "--clock", clock, "--set", "duration_s=1.5", "--no-plots")
    seen = _plain(_in_a_terminal(*args, "--out", str(tmp_path / "tty")))
    summary = json.loads((tmp_path / "tty" / "summary.json").read_text())
    assert summary["exit_status"] == 0, seen[-2000:]
    for user in range(3):  # every user's row: its number, a phase, a step, a position [m]
        assert re.search(rf"│ +{user} │ (joining|ready|running|done) +│ +\d+ │ +-?\d\.\d{{5}} │", seen), seen[-3000:]
    deltas = [float(d) for d in re.findall(r"│ Δ \[m\] │.*?│ +(\d\.\d{3}e[-+]\d\d) │", seen)]
    assert deltas and deltas[-1] == pytest.approx(summary["delta_final_m"], rel=1e-3)  # the final positions' Δ
    assert ("deadline misses [%]" in seen) == (clock == "realtime")  # lockstep has no deadlines
    if clock == "realtime":
        return  # what --no-live and a pipe show depends on no clock: lockstep's runs are the faster
    bar_only = _plain(_in_a_terminal(*args, "--no-live", "--out", str(tmp_path / "bar")))
    assert f"{clock} run" in bar_only and "Δ [m]" not in bar_only
    piped = cli(*args, "--out", tmp_path / "piped")
    assert piped.returncode == 0 and "Δ [m]" not in piped.stdout + piped.stderr and f"{clock} run" not in piped.stderr


def test_a_signal_after_the_command_is_done_cannot_replace_its_status(monkeypatch):
    """The campaign's seed 149: a SIGINT landing as the interpreter shut down ended the command by the
    signal (status −2) after its run had ended 3. Once main() has its status, late signals are ignored."""
    import signal

    from haptic_coop.orchestrator.cli.main import main

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        assert main(["config", "three_users_avg.yaml", "--json"]) == 0  # a caller's argv: its handlers stay
        assert all(signal.getsignal(s) is before[s] for s in before)
        monkeypatch.setattr("sys.argv", ["orchestrator", "config", "three_users_avg.yaml", "--json"])
        assert main() == 0  # the process's own command: it ends next, whatever signal comes
        assert all(signal.getsignal(s) is signal.SIG_IGN for s in before)
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
