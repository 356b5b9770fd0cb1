"""Lockstep: virtual time over real Zenoh; with any delay, jitter and loss it equals the reference bit for bit."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from _runhelp import CONFIGS, assert_no_peer_left, config, wait_running

from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.peer.model.divergence import first_divergence

pytestmark = pytest.mark.processes


@pytest.mark.parametrize(
    "name,overrides",
    [
        ("three_users_avg.yaml", ["network.delay_ms=3", "network.jitter_ms=2", "network.loss=20", "network.seed=7"]),
        (
            "three_users_trad.yaml",
            [
                "network.delay_ms=1",
                "network.jitter_ms=4",
                "network.jitter_distribution=normal",
                "network.loss=5",
                "network.duplicate=5",
                "network.seed=3",
            ],
        ),
        (  # dead reckoning of the stale states
            "three_users_avg.yaml",
            ["network.stale=extrapolate", "network.delay_ms=4", "network.jitter_ms=3", "network.loss=10"],
        ),
    ],
)
def test_lockstep_equals_reference(name, overrides):
    cfg = config(name, "clock=lockstep", "duration_s=1.0", *overrides)
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None, s["error"]
    assert s["steps"] == 1000
    assert s["reference_max_error_m"] == 0.0
    assert s["replay_max_error_m"] == 0.0
    assert s["used_step_differences"] == 0
    ref = simulate(cfg)
    assert np.array_equal(res.trace.x_copy, ref.x_copy)
    assert np.array_equal(res.trace.used_step, ref.used_step)
    assert sum(link["lost"] for link in s["links"]) > 0  # the shim did drop messages
    assert_no_peer_left(s)


ASYMMETRIC = 'network.links=[{"src": 0, "dst": 2, "delay_ms": 2}]'  # peer 0 may batch 2 states, the others 5


def test_batch_limit_is_the_shortest_constant_outgoing_delay():
    from haptic_coop.peer.process.loops import batch_limit

    assert [batch_limit(config("three_users_avg.yaml", "network.delay_ms=1"), i) for i in range(3)] == [1, 1, 1]
    assert [batch_limit(config("three_users_avg.yaml", "network.delay_ms=5", ASYMMETRIC), i) for i in range(3)] == [
        2,
        5,
        5,
    ]
    assert batch_limit(config("three_users_avg.yaml", "network.delay_ms=5", "network.jitter_ms=1"), 1) == 1
    assert batch_limit(config("three_users_avg.yaml", "network.delay_ms=500"), 0) == 64  # MAX_BATCH


def test_pipelined_lockstep_batches_and_still_equals_the_reference():
    """With delays of d >= 2 steps a peer runs ahead of its neighbours and sends the states it
    computed between two waits in one put; every state still arrives, once, and the run is the
    reference bit for bit."""
    cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=2.0", "network.delay_ms=5", ASYMMETRIC)
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None, s["error"]
    assert s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0
    ref = simulate(cfg)
    assert np.array_equal(res.trace.x_copy, ref.x_copy)
    assert np.array_equal(res.trace.used_step, ref.used_step)
    for p in s["peers"]:
        # every state it needed came (the last few, needed by no update, may come after its loop)
        assert p["messages_sent"] == 2001 and 2 * (2001 - 5) <= p["messages_received"] <= 2 * 2001, p
        # a batch has 2 … limit states (peer 0: 2, the others 5); most states went in one
        limit = 2 if p["index"] == 0 else 5
        assert 2001 / (2 * limit) <= p["batches_sent"] <= 2001 / 2, p
    assert all(link["sent"] >= 2001 - 5 and link["rejected"] == 0 for link in s["links"])
    assert_no_peer_left(s)


@pytest.mark.parametrize("mass_kg, stable", [(0.143, True), (0.139, False), (0.05, False)])
def test_stability_verdict_of_a_run(mass_kg, stable):
    """The run's own verdict matches the exact boundary (traditional, 0.1410 kg); an unstable run
    stops where its copies pass 10⁶ m, at the reference's step, and equals the reference up to there."""
    cfg = config("three_users_trad.yaml", "clock=lockstep", "duration_s=1.5", f"svo.mass_kg={mass_kg}")
    s = execute(cfg, join_timeout_s=30).summary
    assert s["error"] is None, s["error"]
    ref = simulate(cfg)
    crossing = first_divergence(ref.x_device, ref.x_copy, ref.live)
    assert (crossing is None) is stable
    assert s["steps"] == (1500 if stable else crossing)
    assert s["diverged"] == (None if stable else {**s["diverged"], "step": crossing, "model_step": crossing})
    assert s["stable"] is stable
    assert s["reference_max_error_m"] == 0.0
    assert_no_peer_left(s)


def test_join_timeout_names_missing_peer():
    """Also: in security.mode none, what the run announces names no credentials file."""
    cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=0.2", "security.mode=none")
    t = time.monotonic()
    said: list[str] = []
    res = execute(cfg, join_timeout_s=3, external=[2], announce=said.append)  # peer 2 "on another host" never comes
    assert time.monotonic() - t < 20
    assert res.summary["error"] and "[2] never joined" in res.summary["error"]
    assert_no_peer_left(res.summary)
    assert len(said) == 2 and said[0].endswith("; no credentials (security.mode none)"), said
    assert said[1].startswith(f"start peer 2 by hand: peer --run-id {res.summary['run_id']} --index 2 --connect tcp/")
    assert "credentials" not in said[1] and said[1].endswith(" [--listen tcp/<this host>:<port>]"), said


def test_ctrl_c_writes_partial_run_and_leaves_no_peer(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "orchestrator",
            "run",
            f"{CONFIGS}/three_users_avg.yaml",
            "--out",
            str(out),
            "--set",
            "duration_s=30",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    wait_running(proc, out, 3)
    time.sleep(0.5)  # some steps into the run
    proc.send_signal(signal.SIGINT)
    table, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err.decode()
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True
    assert 0 < s["steps"] < 30000
    assert (out / "trace.npz").exists()
    assert (out / "positions.png").exists() and (out / "delta.png").exists()  # drawn too, marked partial
    # no row says ok: each names the interrupt and its step (a peer stops where it was)
    assert all(p["outcome"].startswith("stopped by the interrupt at step ") for p in s["peers"]), s["peers"]
    assert "stopped by the interrupt at step" in table.decode() and "0 (ok)" not in table.decode()
    assert f"(over the {s['steps']} steps collected)" in table.decode()
    assert_no_peer_left(s)
