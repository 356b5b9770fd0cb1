"""network.shim: condition resolution, schedules, duplicates, determinism, the reference's view."""

from __future__ import annotations

import numpy as np
import pytest

from haptic_coop.network.shim.schedule import NEVER, delay_steps, link_conditions, link_schedule, used_steps
from haptic_coop.orchestrator.config import resolved, validate

RATE = 1000.0


def _cfg(network: dict, n_users: int = 3) -> dict:
    return resolved(validate({"users": {"count": n_users}, "network": network}))["network"]


def test_delay_steps():
    assert delay_steps(0.2, RATE) == 1
    assert list(delay_steps([1.0, 1.5, 2.5, 2.6, 20.0], RATE)) == [1, 2, 2, 3, 20]
    assert delay_steps(10.0, 500.0) == 5


def test_constant_delay_is_the_old_behaviour():
    s = link_schedule(_cfg({"delay_ms": 1.0}), 0, 1, 101, RATE)
    assert np.array_equal(s.usable_step, np.arange(101) + 1)
    assert not s.lost.any() and not s.duplicated.any()
    assert np.array_equal(used_steps(s, 100), np.arange(-1, 100))


def test_link_conditions_resolution():
    net = _cfg(
        {
            "delay_ms": 2.0,
            "loss": 1.0,
            "links": [{"src": 0, "dst": 1, "delay_ms": 7.0}, {"src": 0, "dst": 1, "gemodel": {"p": 5.0}}],
            "schedule": [
                {"start_s": 1.0, "delay_ms": 9.0},
                {"start_s": 2.0, "end_s": 2.5, "loss": 100.0},
                {"start_s": 2.2, "end_s": 2.3, "dst": 2, "loss": 0.0},
            ],
        }
    )
    segs = link_conditions(net, 0, 1)
    assert [(a, b) for a, b, _ in segs] == [(0.0, 1.0), (1.0, 2.0), (2.0, 2.5), (2.5, float("inf"))]
    c0 = segs[0][2]
    assert c0["delay_ms"] == 7.0 and c0["loss"] == 0.0
    assert c0["gemodel"] == {"p": 5.0, "r": None, "one_minus_h": 100.0, "one_minus_k": 0.0}  # r: 1 − p, as tc
    assert segs[1][2]["delay_ms"] == 9.0 and segs[1][2]["gemodel"] is not None
    assert segs[2][2]["loss"] == 100.0 and segs[2][2]["gemodel"] is None  # loss replaces gemodel
    assert segs[3][2] == segs[1][2]
    # link 1→2: untouched by links, reaches the dst-restricted entry; later entries win
    segs = link_conditions(net, 1, 2)
    loss_at = {a: c["loss"] for a, _, c in segs}
    assert loss_at[0.0] == 1.0 and loss_at[2.0] == 100.0 and loss_at[2.2] == 0.0 and loss_at[2.3] == 100.0
    # link 2→0: no dst-2 entry
    assert all(c["loss"] != 0.0 for _, _, c in link_conditions(net, 2, 0))


def test_schedule_delay_step_and_outage():
    net = _cfg(
        {
            "delay_ms": 1.0,
            "schedule": [{"start_s": 1.0, "delay_ms": 20.0}, {"start_s": 2.0, "end_s": 2.5, "loss": 100.0}],
        }
    )
    s = link_schedule(net, 0, 1, 3001, RATE)
    steps = s.usable_step - np.arange(3001)
    assert (steps[:1000] == 1).all() and (steps[1000:2000] == 20).all()
    assert s.lost[2000:2500].all() and not s.lost[:2000].any() and not s.lost[2500:].any()
    assert (s.usable_step[s.lost] == NEVER).all()
    used = used_steps(s, 3000)
    assert used[1000] == 999 and used[1019] == 999 and used[1020] == 1000  # the step holds the last old one
    assert used[2519] == 1999 and used[2520] == 2500  # the outage


def test_duplicates():
    net = {"duplicate": 20.0, "delay_ms": 10.0, "jitter_ms": 5.0, "seed": 3}
    s = link_schedule(net, 0, 1, 100_000, RATE)
    assert s.duplicated.mean() == pytest.approx(0.20, abs=0.005)
    # The message is usable at its earlier copy: duplicated messages arrive earlier on average.
    assert s.delay_ms[s.duplicated].mean() < s.delay_ms[~s.duplicated].mean() - 1.0
    # With loss, netem draws duplicate first: count = 1 + dup − lost, so a duplicated message that
    # its loss draw drops still goes once, and the clone faces its own loss draw.
    s = link_schedule({**net, "loss": 50.0}, 0, 1, 100_000, RATE)
    assert s.lost.mean() == pytest.approx(0.5 * 0.8, abs=0.005)
    assert not (s.duplicated & s.lost).any()
    assert s.duplicated.mean() == pytest.approx(0.2 * 0.5 * 0.5, abs=0.005)
    # So loss 100 % with a duplicate is no outage: 10 % goes through, once.
    s = link_schedule({"duplicate": 10.0, "loss": 100.0}, 0, 1, 100_000, RATE)
    assert (~s.lost).mean() == pytest.approx(0.1, abs=0.005) and not s.duplicated.any()
    s = link_schedule({"duplicate": 100.0, "loss": 100.0}, 0, 1, 1000, RATE)
    assert not s.lost.any() and not s.duplicated.any()


def test_determinism_and_independence():
    net = {
        "delay_ms": 5.0,
        "jitter_ms": 3.0,
        "jitter_distribution": "paretonormal",
        "jitter_correlation": 25.0,
        "loss": 10.0,
        "loss_correlation": 25.0,
        "duplicate": 5.0,
        "seed": 42,
    }
    a = link_schedule(net, 0, 1, 5000, RATE)
    b = link_schedule(dict(net), 0, 1, 5000, RATE)
    for f in ("delay_ms", "lost", "duplicated", "usable_step", "corrupt_bits", "reordered", "overlimit"):
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=f == "delay_ms")
    other_seed = link_schedule({**net, "seed": 43}, 0, 1, 5000, RATE)
    other_link = link_schedule(net, 1, 0, 5000, RATE)
    for c in (other_seed, other_link):
        assert not np.array_equal(a.delay_ms, c.delay_ms, equal_nan=True) and not np.array_equal(a.lost, c.lost)
    # A message's fate does not depend on how many messages are computed.
    longer = link_schedule(net, 0, 1, 9000, RATE)
    assert np.array_equal(longer.usable_step[:5000], a.usable_step)
    assert np.array_equal(longer.delay_ms[:5000], a.delay_ms, equal_nan=True)
    # Nor a schedule's later change on earlier messages.
    later = link_schedule({**net, "schedule": [{"start_s": 3.0, "delay_ms": 50.0}]}, 0, 1, 5000, RATE)
    assert np.array_equal(later.usable_step[:3000], a.usable_step[:3000])


def test_gemodel_in_config_and_schedule():
    net = _cfg(
        {
            "gemodel": {"p": 2.0, "r": 40.0},
            "seed": 1,
            "schedule": [{"start_s": 1.0, "end_s": 2.0, "gemodel": {"p": 0.0}}],
        }
    )
    s = link_schedule(net, 2, 0, 3000, RATE)
    assert s.lost[:1000].any() and s.lost[2000:].any()
    # p = 0 from t = 1 s: at most the BAD sojourn in progress finishes, then nothing is lost
    assert not s.lost[1100:2000].any()


def test_reference_uses_the_shim():
    from haptic_coop.orchestrator.analysis.reference import scheduled_used_steps

    cfg = resolved(
        validate(
            {
                "users": {"count": 3},
                "duration_s": 0.5,
                "network": {"delay_ms": 3.0, "jitter_ms": 2.0, "loss": 10.0, "seed": 7},
            }
        )
    )
    table = scheduled_used_steps(cfg)
    assert table.shape == (501, 3, 3)
    s = link_schedule(cfg["network"], 2, 1, 501, cfg["rate_hz"])
    assert np.array_equal(table[:, 1, 2], used_steps(s, 500))
    k = np.arange(501)[:, None, None]
    assert (table < np.maximum(k, 1)).all()


def test_one_loss_model_at_a_time():
    """Setting loss, gemodel or loss_state in an override replaces whichever the link had."""
    net = _cfg(
        {
            "gemodel": {"p": 5.0},
            "links": [{"src": 0, "dst": 1, "loss_state": {"p13": 2.0}}, {"src": 1, "dst": 0, "loss": 3.0}],
            "schedule": [{"start_s": 1.0, "dst": 2, "loss": 0.0}],
        }
    )
    c01 = link_conditions(net, 0, 1)[0][2]
    assert c01["loss_state"]["p13"] == 2.0 and c01["gemodel"] is None and c01["loss"] == 0.0
    c10 = link_conditions(net, 1, 0)[0][2]
    assert c10["loss"] == 3.0 and c10["gemodel"] is None and c10["loss_state"] is None
    before, after = (c for _, _, c in link_conditions(net, 0, 2))
    assert before["gemodel"] is not None and after["gemodel"] is None and after["loss"] == 0.0


def test_mappings_are_replaced_whole_with_their_defaults():
    net = _cfg(
        {
            "delay_ms": 5.0,
            "rate": {"bits_per_s": 1e6, "packet_overhead": 24},
            "reorder": {"percent": 10.0, "gap": 4},
            "links": [{"src": 0, "dst": 1, "rate": {"bits_per_s": 2e6}}],
            "schedule": [{"start_s": 1.0, "reorder": {"percent": 0.0}}],
        }
    )
    (_, _, c0), (_, _, c1) = link_conditions(net, 0, 1)
    assert c0["rate"] == {"bits_per_s": 2e6, "packet_overhead": 0, "cell_size": 0, "cell_overhead": 0}
    assert c0["reorder"] == {"percent": 10.0, "correlation": 0.0, "gap": 4}
    s = link_schedule(net, 0, 1, 3000, RATE)
    assert s.reordered[:1000].any() and not s.reordered[1000:].any()  # reorder percent 0: off


def test_schedule_keeps_the_chain_across_a_boundary():
    """A schedule boundary is not a tc qdisc change: the Gilbert–Elliott state carries on."""
    net = _cfg({"gemodel": {"p": 100.0, "r": 0.0}, "schedule": [{"start_s": 0.01, "gemodel": {"p": 0.0, "r": 0.0}}]})
    s = link_schedule(net, 0, 1, 100, RATE)
    # From message 1 on the chain is BAD (p = 100 %) and stays there (r = 0), after the boundary too
    assert not s.lost[0] and s.lost[1:].all()


def test_new_features_reach_the_reference():
    """The reference's used_step table is the shim's, so it replays reorder, rate, slot, limit and corrupt."""
    from haptic_coop.orchestrator.analysis.reference import scheduled_used_steps

    cfg = resolved(
        validate(
            {
                "users": {"count": 3},
                "duration_s": 0.5,
                "network": {
                    "delay_ms": 4.0,
                    "jitter_ms": 2.0,
                    "reorder": {"percent": 20.0},
                    "corrupt": 5.0,
                    "rate": {"bits_per_s": 1.2e6},
                    "limit": 8,
                    "slot": {"min_delay_ms": 0.5, "max_delay_ms": 2.0},
                    "seed": 3,
                },
            }
        )
    )
    table = scheduled_used_steps(cfg)
    for src, dst in ((0, 1), (2, 1)):
        s = link_schedule(cfg["network"], src, dst, 501, cfg["rate_hz"])
        assert s.reordered.any() and (s.corrupt_bits >= 0).any() and s.overlimit.any()
        assert np.array_equal(table[:, dst, src], used_steps(s, 500))


def test_a_shorter_reference_table_is_the_runs_prefix():
    """An interrupted run is compared over fewer steps; with slots, later messages change when earlier
    ones leave, so the reference schedules the whole run (as the peers do) and cuts the table."""
    from haptic_coop.orchestrator.analysis.reference import scheduled_used_steps

    cfg = resolved(
        validate(
            {
                "users": {"count": 2},
                "duration_s": 1.0,
                "network": {
                    "delay_ms": 3.0,
                    "jitter_ms": 3.0,
                    "slot": {"min_delay_ms": 1.0, "max_delay_ms": 4.0, "packets": 2},
                },
            }
        )
    )
    full = scheduled_used_steps(cfg)
    assert np.array_equal(scheduled_used_steps(cfg, 400), full[:401])
    short = link_schedule(cfg["network"], 0, 1, 401, cfg["rate_hz"])
    long = link_schedule(cfg["network"], 0, 1, 1001, cfg["rate_hz"])
    assert not np.array_equal(short.delay_ms[380:], long.delay_ms[380:401], equal_nan=True)  # why it matters
