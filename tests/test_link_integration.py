"""Issue-3 integration: two real peer processes over Zenoh on 127.0.0.1, 1 kHz realtime,
delay 5 ms, jitter 1 ms (uniform), loss 10 %: the measured per-link figures match the configuration."""

from __future__ import annotations

import math

import pytest
from _runhelp import assert_no_peer_left, config

from orchestrator.engine.run import execute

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
