"""Divergence is an outcome: a copy past 10⁶ m (or not finite) ends the run there as ``diverged at
step k``, at the step the reference model names, with no numpy warning and no overflow in the
table; and every peer's row says what happened to it in this run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.report.outcome import live_state, peer_outcome
from haptic_coop.peer.model.divergence import DIVERGED_M, diverged, first_divergence

CFG = "configs/three_users_avg.yaml"
UNSTABLE = ("svo.mass_kg=0.02",)  # the paper's loop at m_O = 0.02 kg: ρ ≫ 1, past 10⁶ m in ~10 steps


def test_the_rule_is_one_comparison_nan_included():
    assert not diverged(0.0, DIVERGED_M * (1 - 1e-16))
    assert diverged(0.0, DIVERGED_M) and diverged(-DIVERGED_M, 0.0)
    assert diverged(math.nan, 0.0) and diverged(0.0, math.inf)
    x = np.zeros((5, 2))
    x[3, 1] = np.nan
    live = np.ones((5, 2), bool)
    assert first_divergence(x, np.zeros((5, 2)), live) == 3
    live[3, 1] = False  # a site without a state (NaN there by design) has not diverged
    assert first_divergence(x, np.zeros((5, 2)), live) is None


def test_the_reference_crosses_where_its_growth_says():
    cfg = resolved(load(CFG, list(UNSTABLE)))
    ref = simulate(cfg, n_steps=200)
    k = first_divergence(ref.x_device, ref.x_copy, ref.live)
    assert k is not None
    worst = np.max(np.abs(np.concatenate([ref.x_device, ref.x_copy], axis=1)), axis=1)
    assert worst[k] >= DIVERGED_M > worst[k - 1]  # the first row past the bound, from the rows themselves


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_diverging_run_stops_there_as_the_model_does(cli, tmp_path, clock):
    out = tmp_path / "run"
    sets = [a for u in UNSTABLE for a in ("--set", u)]
    proc = cli("run", CFG, "--clock", clock, "--allow-unstable", "--no-plots", "--out", str(out), *sets)
    assert proc.returncode == 0, proc.stderr
    assert "Warning" not in proc.stderr and "overflow" not in proc.stderr, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    ref = simulate(s["config"], n_steps=200)
    k = first_divergence(ref.x_device, ref.x_copy, ref.live)
    div = s["diverged"]
    assert div["step"] == div["model_step"] == s["steps"]  # the replay of what the peers used
    if clock == "lockstep":  # ... which is the seeded reference itself
        assert div["step"] == k
    assert s["verdict"]["ok"] and s["stable"] is False and s["preflight"]["stable"] is False
    key = "reference_max_error_m" if clock == "lockstep" else "replay_max_error_m"
    assert s[key] == 0.0
    # realtime: a late state may move a crossing by a step; the replay of what was used is the model then
    model = ref if clock == "lockstep" else simulate(s["config"], n_steps=200, used_step=_used(out, 200))
    for i, p in enumerate(s["peers"]):  # its own crossing (the model's for that user), or stopped for another's
        own = first_divergence(model.x_device[:, [i]], model.x_copy[:, [i]], model.live[:, [i]])
        assert p["outcome"] in (f"diverged at step {own}", f"stopped because a copy diverged at step {p['steps']}"), p
    assert f"diverged at step {div['step']}" in proc.stdout and "stable: no, diverged at step" in proc.stdout
    assert "e+" not in proc.stdout.split("stable:")[0]  # positions as numbers of at most 10⁶ m


def _used(run, n_steps: int) -> np.ndarray:
    """The used steps the run recorded, its first rows, then the seeded schedule's (trace.npz)."""
    from haptic_coop.orchestrator.analysis.reference import scheduled_used_steps
    from haptic_coop.orchestrator.report.traces import read_npz

    summary = json.loads((run / "summary.json").read_text())
    recorded = read_npz(run / "trace.npz")["used_step"]
    used = scheduled_used_steps(summary["config"], n_steps)
    used[: len(recorded)] = recorded
    return used


def test_outcomes_say_what_happened():
    common = dict(step=2000, started=True, failed=None, interrupted=False, diverged_run=False, n_steps=2000)
    assert peer_outcome(phase="done", join=0, leave=10**9, **common) == "done"
    assert peer_outcome(phase="done", join=500, leave=1500, **common) == "joined at step 500, left at step 1500"
    assert (
        peer_outcome(phase="stopped", join=0, leave=10**9, **{**common, "step": 440, "interrupted": True})
        == "stopped by the interrupt at step 440"
    )
    assert peer_outcome(phase=None, join=0, leave=10**9, **{**common, "started": False}) == "not started"
    failed = {"last_step": 12, "exit_how": "killed by SIGKILL"}
    assert peer_outcome(phase="running", join=0, leave=10**9, **{**common, "failed": failed}).startswith(
        "failed at step 12: killed by SIGKILL"
    )
    assert live_state({"phase": "running", "step": 3, "n_steps": 4000}, join=1000, leave=10**9) == "joins at step 1000"
    assert live_state({"phase": "done", "step": 4000, "n_steps": 4000}, join=0, leave=2000) == "left at step 2000"
    assert live_state(None, join=0, leave=10**9) == "no status yet"


def test_plot_draws_what_run_drew(cli, tmp_path):
    """One drawing for run and plot: the redrawn figures are the run's, byte for byte."""
    out, again = tmp_path / "run", tmp_path / "again"
    assert cli("run", CFG, "--clock", "lockstep", "--set", "duration_s=0.5", "--out", str(out)).returncode == 0
    proc = cli("plot", str(out), "--out", str(again))
    assert proc.returncode == 0, proc.stderr
    for name in ("positions.png", "delta.png"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_a_partial_run_says_so_on_its_figures():
    from haptic_coop.orchestrator.report.run_files import partial_note

    whole = {"steps": 2000, "n_steps_planned": 2000}
    assert partial_note(whole) == ""
    assert partial_note({**whole, "steps": 440, "interrupted": True}) == "partial: interrupted at step 440 of 2000"
    div = {"step": 11, "t_s": 0.011}
    assert partial_note({**whole, "steps": 11, "diverged": div}) == "diverged at step 11 (0.011 s): stopped there"


def test_an_interrupt_before_anything_ran_is_one_line(monkeypatch, capsys):
    from haptic_coop.orchestrator.cli import main as cli_main
    from haptic_coop.orchestrator.cli import run as cli_run

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_run, "command", interrupted)
    assert cli_main.main(["run", CFG]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["orchestrator run: interrupted before anything ran: nothing was collected or written"]


def test_at_80_columns_the_run_table_keeps_every_compared_value_whole():
    import io

    from rich.console import Console

    from haptic_coop.orchestrator.cli.common import literal
    from haptic_coop.orchestrator.cli.run import run_table

    cfg = resolved(load(CFG, []))
    peers = [
        {
            "index": i,
            "steps": 2000,
            "deadline_misses": 3,
            "lateness_us_p50": 117.0,
            "lateness_us_p99": 30712.0,
            "lateness_us_max": 148352.0,
            "exit": 0,
            "outcome": "stopped by the interrupt at step 1711",
        }
        for i in range(3)
    ]
    s = {
        "config": cfg,
        "clock": "realtime",
        "n_users": 3,
        "servers": [],
        "steps": 2000,
        "wall_s": 2.01,
        "peers": peers,
        "positions_final_m": [-0.0233312, -0.0283376, 773404.98146],
        "reference_positions_final_m": [-0.0233301, -0.0283399, -1546810.10235],
    }
    c = Console(width=80, file=io.StringIO(), force_terminal=True, color_system=None)
    c.print(literal(run_table(s, ["users={count: 3}"])))
    text = c.file.getvalue()
    assert max(len(line) for line in text.splitlines()) <= 80
    for value in ("-0.02333", "-0.02834", "773404.98146", "-1546810.10235", "0.15"):  # each whole, on one line
        assert value in text, (value, text)
    assert "…" not in text  # nothing cut: what does not fit (lateness, the outcome) wraps


def test_a_late_start_is_not_a_missed_update():
    """The live view showed deadline misses of 101 %: the start tick (update 0) was counted."""
    from haptic_coop.network.wire.timebase import now_ns
    from haptic_coop.peer.process.clock import RealtimeClock

    period = 1_000_000
    clock = RealtimeClock(now_ns() - 50 * period, period)  # started 50 periods ago: every tick is late
    clock.wait(0)
    assert clock.misses == 0
    clock.wait(1)
    clock.wait(2)
    assert clock.misses == 2  # one per update, so the share of missed updates is at most 100 %


def test_a_live_table_taller_than_the_terminal_keeps_its_delta_row():
    import io

    from rich.console import Console

    from haptic_coop.orchestrator.cli.live import LiveView
    from haptic_coop.orchestrator.report.live import snapshot

    statuses = {
        i: {"phase": "running", "step": 100 + i, "n_steps": 2000, "x_copy": 0.001 * i, "v_copy": 0.0, "misses": 0}
        for i in range(20)
    }
    view = LiveView(False, 20, 2000, "lockstep")
    table = view._table(snapshot(statuses, 20, realtime=False), max_rows=6)
    c = Console(width=80, file=io.StringIO(), force_terminal=True, color_system=None)
    c.print(table)
    text = c.file.getvalue()
    assert "+15" in text and "more users (steps 105–119)" in text  # the rest in one row
    assert "Δ [m]" in text and "over 20 copies" in text  # Δ still over every copy, and shown
    assert text.count("running") == 5
