"""Real peer processes over Zenoh on 127.0.0.1: the measured per-link figures match the configuration.

Realtime: two peers at 1 kHz, delay 5 ms, jitter 1 ms (uniform), loss 10 %. Lockstep: three
peers with netem's loss, duplicate, reorder, gemodel and rate; each link's counters are the
shim's schedule to the message, their rates those netem's definitions give, and the run
equals the reference bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _runhelp import assert_no_peer_left, config

from haptic_coop.network.shim.schedule import link_schedule, wire_bytes
from haptic_coop.orchestrator.engine.run import execute

pytestmark = pytest.mark.processes


def test_two_peers_link_figures():
    cfg = config(
        "three_users_avg.yaml",
        "clock=realtime",
        "duration_s=3.0",
        "users=[{force_n: 5.0, x0_m: -0.15}, {force_n: -5.0, x0_m: 0.15}]",
        "network.delay_ms=5",
        "network.jitter_ms=1",
        "network.loss=10",
        "network.seed=11",
    )
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None, s["error"]
    assert s["n_users"] == 2 and s["steps"] == 3000
    links = {(link["src"], link["dst"]): link for link in s["links"]}
    assert set(links) == {(0, 1), (1, 0)}
    for key, link in links.items():
        assert link["sent"] >= 2500, (key, link)
        assert link["loss_rate"] == pytest.approx(0.10, abs=0.03), (key, link)
    assert s["replay_max_error_m"] <= 1e-9
    assert_no_peer_left(s)
    if s["deadline_miss_rate"] > 0.01:
        # The realised delay is max(drawn, arrival - send): a peer that cannot keep time
        # (another job hogging both cores) adds its own lateness to it.
        pytest.skip(f"machine overloaded: deadline-miss rate {s['deadline_miss_rate']:.1%}; delay figures not checked")
    for key, link in links.items():
        assert link["sent"] >= 2995, (key, link)  # the transport lost nothing (bar the very last)
        assert link["delay_ms_mean"] == pytest.approx(5.0, abs=0.3), (key, link)
        assert 5.8 <= link["delay_ms_p99"] <= 6.6, (key, link)  # uniform on [4, 6) ms
        # uniform jitter ±1 ms: std 1/sqrt(3) ms. One stall of a peer (tens of ms) is enough to
        # inflate the std, so it is checked only for a run without one.
        if max(p["lateness_us_max"] for p in s["peers"]) < 3000:
            assert link["delay_ms_std"] == pytest.approx(1 / math.sqrt(3), abs=0.2), (key, link)
    assert s["stable"] is True


def _tol(p: float, n: int) -> float:
    return 4.5 * math.sqrt(p * (1 - p) / n) + 1e-9


def _lockstep(*overrides: str) -> tuple[dict, dict]:
    cfg = config("three_users_avg.yaml", "clock=lockstep", "duration_s=2.0", *overrides)
    s = execute(cfg, join_timeout_s=30).summary
    assert s["error"] is None, s["error"]
    assert s["steps"] == 2000
    assert s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0 and s["used_step_differences"] == 0
    assert_no_peer_left(s)
    for link in s["links"]:
        # The (reliable, ordered) transport brought messages 0 … sent-1 by the end; lockstep waits
        # only for the ones it uses, so the last few may still be on their way.
        n = link["sent"]
        assert n >= 1900, link
        sched = link_schedule(cfg["network"], link["src"], link["dst"], 2001, cfg["rate_hz"])
        for key, fate in (("lost", sched.lost), ("duplicated", sched.duplicated), ("overlimit", sched.overlimit)):
            assert link[key] == int(fate[:n].sum()), (key, link)
        assert link["reordered"] == int(sched.reordered[:n].sum()), link
        assert link["delay_ms_mean"] == pytest.approx(float(np.nanmean(sched.delay_ms[:n])))
    total = {k: sum(link[k] for link in s["links"]) for k in ("sent", "lost", "duplicated", "reordered", "overlimit")}
    return s, total


def test_lockstep_loss_duplicate_reorder_as_netem():
    """loss 10 %, duplicate 20 %, reorder 25 %: a message is lost with L(1 − D), arrives twice with
    D(1 − L)², and each copy that goes skips the 5 ms delay with P (gap 1)."""
    s, t = _lockstep(
        "network.delay_ms=5",
        "network.loss=10",
        "network.duplicate=20",
        "network.reorder={percent: 25}",
        "network.seed=5",
    )
    L, D, P, n = 0.10, 0.20, 0.25, t["sent"]
    assert t["lost"] / n == pytest.approx(L * (1 - D), abs=_tol(L * (1 - D), n))
    assert t["duplicated"] / n == pytest.approx(D * (1 - L) ** 2, abs=_tol(D * (1 - L) ** 2, n))
    copies = n - t["lost"] + t["duplicated"]
    assert t["reordered"] / copies == pytest.approx(P, abs=_tol(P, copies))
    assert all(link["stale"] > 0 for link in s["links"])  # reordering: older states arrive after newer ones


def test_lockstep_gemodel_and_rate_as_netem():
    """gemodel p 10 % with tc's defaults loses 10 % (r = 1 − p); rate 2 Mbit/s adds each packet's
    serialisation, len·8/rate, to the 2 ms delay (the link keeps up: no queue)."""
    s, t = _lockstep(
        "network.delay_ms=2", "network.gemodel={p: 10}", "network.rate={bits_per_s: 2000000}", "network.seed=8"
    )
    n = t["sent"]
    assert t["lost"] / n == pytest.approx(0.10, abs=_tol(0.10, n))  # r = 1 − p: the chain has no memory
    pt_ms = wire_bytes(0, np.arange(2001)) * 8 / 2e6 * 1e3
    for link in s["links"]:
        assert link["delay_ms_mean"] == pytest.approx(2.0 + pt_ms.mean(), abs=0.01), link
        assert link["delay_ms_std"] < 0.01


def test_lockstep_rate_overload_drops_at_the_limit():
    """rate 1 Mbit/s cannot carry one ~184-byte packet per ms: the queue fills to limit 20, and
    the rest is dropped (netem's overlimit) — about 1 − (1 ms / packet time) of the messages."""
    s, t = _lockstep("network.delay_ms=1", "network.rate={bits_per_s: 1000000}", "network.limit=20", "network.seed=2")
    pt_ms = float(wire_bytes(0, 1000)) * 8 / 1e6 * 1e3
    assert t["overlimit"] == t["lost"] > 0
    assert t["lost"] / t["sent"] == pytest.approx(1 - 1 / pt_ms, abs=0.02)
    for link in s["links"]:
        # a message let in finds at most limit − 1 = 19 ahead of it, the first of them part-sent
        assert 1 + 18 * pt_ms <= link["delay_ms_mean"] <= 1 + 20 * pt_ms, link
