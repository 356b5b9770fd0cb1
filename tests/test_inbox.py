"""network.inbox: the receiver reproduces the reference's used_steps, counts what it drops."""

from __future__ import annotations

import threading
import time
import zlib

import msgpack
import numpy as np
import pytest

from haptic_coop.network.shim.inbox import Inbox, flip_bit
from haptic_coop.network.shim.schedule import link_schedule, used_steps
from haptic_coop.network.wire.codec import CHECKSUM_BYTES, VERSION, decode_state, encode_batch, encode_state


def sealed(body: bytes) -> bytes:
    return body + zlib.crc32(body).to_bytes(CHECKSUM_BYTES, "little")


RATE = 1000.0
N_STEPS = 3000

ROUGH = {
    "delay_ms": 4.0,
    "jitter_ms": 3.0,
    "jitter_distribution": "normal",
    "jitter_correlation": 10.0,
    "loss": 5.0,
    "loss_correlation": 20.0,
    "duplicate": 5.0,
    "seed": 11,
    "links": [
        {
            "src": 2,
            "dst": 0,
            "gemodel": {"p": 2.0, "r": 30.0, "one_minus_h": 90.0, "one_minus_k": 1.0},
            "jitter_distribution": "paretonormal",
            "jitter_ms": 6.0,
        }
    ],
    "schedule": [
        {"start_s": 1.0, "delay_ms": 9.0},
        {"start_s": 2.0, "end_s": 2.5, "loss": 100.0},
        {"start_s": 0.5, "end_s": 0.7, "src": 1, "jitter_distribution": "pareto", "jitter_ms": 8.0},
    ],
}

NETEM = {
    "delay_ms": 6.0,
    "jitter_ms": 3.0,
    "duplicate": 10.0,
    "corrupt": 4.0,
    "reorder": {"percent": 15.0, "correlation": 0.0, "gap": 2},
    "rate": {"bits_per_s": 1.3e6, "packet_overhead": 0, "cell_size": 0, "cell_overhead": 0},
    "limit": 10,
    "seed": 4,
    "links": [
        {"src": 3, "dst": 0, "loss_state": {"p13": 3.0, "p31": 30.0, "p32": 10.0, "p23": 40.0, "p14": 1.0}},
    ],
    "schedule": [
        {
            "start_s": 1.0,
            "end_s": 2.0,
            "slot": {"min_delay_ms": 1.0, "max_delay_ms": 3.0, "packets": 2, "bytes": 0, "distribution": None},
        }
    ],
}


def _x(src, m):
    return src * 1000.0 + m * 1e-3


def _feed_in_order(inbox, n_users, receiver, n_steps):
    """All messages of step m from every sender, in step order (a reliable transport)."""
    for m in range(n_steps + 1):
        for s in range(n_users):
            if s != receiver:
                inbox.deliver(encode_state("run", s, m, _x(s, m), -_x(s, m), time.time_ns()), 0)


@pytest.mark.parametrize("network", [{"delay_ms": 1.0, "seed": 1}, ROUGH, NETEM], ids=["constant", "rough", "netem"])
def test_lockstep_take_equals_used_steps(network):
    n_users, receiver = 4, 0
    inbox = Inbox("run", receiver, n_users, network, RATE, N_STEPS, initial=(0.25, 0.0))
    expected = {s: used_steps(link_schedule(network, s, receiver, N_STEPS + 1, RATE), N_STEPS) for s in (1, 2, 3)}
    # Interleave: deliver messages of step m, then take(m + 1), as a lockstep peer would,
    # after checking missing() — the shape of the real loop.
    for m in range(N_STEPS + 1):
        for s in (1, 2, 3):
            inbox.deliver(encode_state("run", s, m, _x(s, m), -_x(s, m), 0), 0)
        k = m + 1
        if k > N_STEPS:
            break
        assert inbox.missing(k) == []
        steps, xs, vs = inbox.take(k)
        assert steps == [int(expected[s][k]) for s in (1, 2, 3)], k
        for s, step, x, v in zip((1, 2, 3), steps, xs, vs, strict=False):
            assert (x, v) == ((0.25, 0.0) if step < 0 else (_x(s, step), -_x(s, step)))
    stats = inbox.link_stats()
    assert [d["src"] for d in stats] == [1, 2, 3]
    for d in stats:
        sched = link_schedule(network, d["src"], receiver, N_STEPS + 1, RATE)
        assert d["sent"] == N_STEPS + 1
        assert d["lost"] == int(sched.lost.sum())
        assert d["duplicated"] == int(sched.duplicated.sum())
        assert d["corrupted"] == int(sched.corrupted.sum()) and d["corrupt_undetected"] == 0
        assert d["reordered"] == int(sched.reordered.sum()) and d["overlimit"] == int(sched.overlimit.sum())
        assert d["late_by_transport"] == 0
        assert d["delay_ms_mean"] == pytest.approx(float(np.nanmean(sched.delay_ms)))
    if network is ROUGH:
        assert all(d["lost"] > 0 and d["duplicated"] > 0 and d["stale"] > 0 for d in stats)
    if network is NETEM:
        for d in stats:
            assert d["corrupted"] > 0 and d["reordered"] > 0 and d["overlimit"] > 0 and d["duplicated"] > 0, d


def test_take_all_at_once_after_bulk_delivery():
    """Delivering everything first (reordered arrival order too) gives the same table."""
    inbox = Inbox("run", 1, 3, ROUGH, RATE, 1500)
    msgs = [(s, m) for m in range(1501) for s in (0, 2)]
    rng = np.random.default_rng(0)
    rng.shuffle(msgs)
    for s, m in msgs:
        inbox.deliver(encode_state("run", s, m, _x(s, m), 0.0, 0), 0)
    exp = [used_steps(link_schedule(ROUGH, s, 1, 1501, RATE), 1500) for s in (0, 2)]
    # Taking only at k (skipping updates) must still give the newest usable.
    for k in (1, 10, 500, 999, 1000, 1200, 1500):
        assert inbox.take(k)[0] == [int(exp[0][k]), int(exp[1][k])]


def test_missing():
    net = {"delay_ms": 2.0}
    inbox = Inbox("run", 0, 3, net, RATE, 100)
    assert inbox.missing(1) == []  # nothing usable before step 2 with 2 ms
    assert inbox.missing(2) == [1, 2]
    inbox.deliver(encode_state("run", 1, 0, 1.0, 0.0, 0), 0)
    assert inbox.missing(2) == [2]
    inbox.deliver(encode_state("run", 2, 0, 2.0, 0.0, 0), 0)
    assert inbox.missing(2) == []
    assert inbox.take(2) == ([0, 0], [1.0, 2.0], [0.0, 0.0])


def test_lost_messages_are_never_waited_for():
    net = {"delay_ms": 1.0, "schedule": [{"start_s": 0.010, "end_s": 0.020, "loss": 100.0}]}
    inbox = Inbox("run", 0, 2, net, RATE, 40)
    for m in range(41):
        inbox.deliver(encode_state("run", 1, m, float(m), 0.0, 0), 0)
    for k in range(1, 41):
        assert inbox.missing(k) == []
        step = inbox.take(k)[0][0]
        assert step == (9 if 11 <= k <= 20 else k - 1)
    assert inbox.link_stats()[0]["lost"] == 10


def test_bad_input_is_dropped_and_counted():
    inbox = Inbox("run", 0, 3, {"delay_ms": 1.0}, RATE, 10, initial=(0.5, 0.1))
    bad = [
        b"",
        b"\xff\xfe",
        b"\x93\x01\x02\x03",
        encode_state("other", 1, 0, 1.0, 0.0, 0),
        encode_state("run", 7, 0, 1.0, 0.0, 0),
        encode_state("run", 0, 0, 1.0, 0.0, 0),
        encode_state("run", 1, 11, 1.0, 0.0, 0),
        sealed(msgpack.packb([VERSION, "run", 1, 0, 1, 0.0, 0])),  # x as an int
        msgpack.packb([VERSION, "run", 1, 0, 1.0, 0.0, 0]),  # valid fields, no checksum
        encode_state("run", True, 0, 1.0, 0.0, 0),
        None,
        12345,
    ]
    for payload in bad:
        inbox.deliver(payload, 0)
    good = encode_state("run", 1, 0, 1.0, 0.0, 0)
    inbox.deliver(good, 0)
    inbox.deliver(good, 0)  # a transport repeat
    rej = inbox.rejected()
    assert rej["foreign_run"] == 1 and rej["sender_out_of_range"] == 1 and rej["own_sender"] == 1
    assert rej["step_out_of_range"] == 1 and rej["wrong_type"] >= 2 and rej["repeated"] == 1
    assert rej["bad_checksum"] >= 1
    assert sum(rej.values()) == len(bad) + 1
    stats = inbox.link_stats()
    assert stats[0]["sent"] == 1 and stats[0]["rejected"] == 2
    assert inbox.take(1) == ([0, -1], [1.0, 0.5], [0.0, 0.1])


def test_realtime_late_and_realised_delay():
    start = 1_000_000_000_000
    T = 1_000_000  # ns
    inbox = Inbox("run", 0, 2, {"delay_ms": 2.0}, RATE, 100, start_ns=start)
    # message 0 sent at start, usable at step 2 (start + 2 ms). It arrives at +1 ms: on time,
    # realised 2 ms. Message 1 sent at start + 1 ms arrives at start + 5 ms (usable at 3): late,
    # realised 4 ms.
    inbox.deliver(encode_state("run", 1, 0, 0.0, 0.0, start), start + T)
    assert inbox.take(3)[0] == [0]  # message 1 has not arrived by update 3
    inbox.deliver(encode_state("run", 1, 1, 1.0, 0.0, start + T), start + 5 * T)
    assert inbox.take(5)[0] == [1]  # used at the first update after its arrival
    d = inbox.link_stats()[0]
    assert d["late_by_transport"] == 1
    assert d["delay_ms_mean"] == pytest.approx(3.0)
    assert d["delay_ms_p99"] == pytest.approx(3.98)


def test_stale_counting_on_reordering():
    # Force reordering: message 0 has a long delay (schedule), message 1 a short one.
    net = {"delay_ms": 1.0, "schedule": [{"start_s": 0.0, "end_s": 0.001, "delay_ms": 5.0}]}
    inbox = Inbox("run", 0, 2, net, RATE, 10)
    for m in range(11):
        inbox.deliver(encode_state("run", 1, m, float(m), 0.0, 0), 0)
    assert [inbox.take(k)[0][0] for k in range(1, 8)] == [-1, 1, 2, 3, 4, 5, 6]
    assert inbox.link_stats()[0]["stale"] == 1  # message 0, usable at 5, long superseded


def test_concurrent_deliver_and_take():
    """The subscriber thread delivers while the loop takes; the end state is the reference's."""
    n_steps = 2000
    inbox = Inbox("run", 0, 3, ROUGH, RATE, n_steps)
    payloads = [encode_state("run", s, m, _x(s, m), 0.0, 0) for m in range(n_steps + 1) for s in (1, 2)]
    errors = []

    def feed():
        try:
            for i, p in enumerate(payloads):
                inbox.deliver(p, 0)
                if i % 64 == 0:
                    time.sleep(0)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    th = threading.Thread(target=feed)
    th.start()
    k = 1
    while k <= n_steps:
        if not inbox.missing(k):
            steps = inbox.take(k)[0]
            exp = (
                [int(used_steps(link_schedule(ROUGH, s, 0, n_steps + 1, RATE), n_steps)[k]) for s in (1, 2)]
                if k % 250 == 0
                else None
            )
            if exp is not None:
                assert steps == exp
            k += 1
        else:
            time.sleep(0)
    th.join()
    assert not errors
    assert sum(d["sent"] for d in inbox.link_stats()) == len(payloads)


def test_flip_bit_flips_one_bit_anywhere():
    payload = encode_state("run", 1, 7, 0.5, 0.25, 10**18)
    seen = set()
    for u in np.linspace(0, 2**32 - 1, 4000).astype(np.int64).tolist():
        out = flip_bit(payload, u)
        diff = [i for i, (a, b) in enumerate(zip(payload, out, strict=True)) if a != b]
        assert len(diff) == 1 and bin(payload[diff[0]] ^ out[diff[0]]).count("1") == 1
        seen.add((diff[0], payload[diff[0]] ^ out[diff[0]]))
    assert len(seen) == 8 * len(payload)  # every bit can be hit


def test_a_corrupted_copy_is_detected_and_never_used():
    """The shim marks copies corrupted; the inbox flips the scheduled bit and the checksum rejects it."""
    net = {"delay_ms": 2.0, "corrupt": 30.0, "seed": 2}
    inbox = Inbox("run", 0, 2, net, RATE, 400)
    sched = link_schedule(net, 1, 0, 401, RATE)
    for m in range(401):
        inbox.deliver(encode_state("run", 1, m, float(m), 0.0, 0), 0)
    exp = used_steps(sched, 400)
    corrupted = set(np.flatnonzero(sched.corrupted > 0).tolist())
    assert len(corrupted) > 50
    for k in range(1, 401):
        step = inbox.take(k)[0][0]
        assert step == exp[k] and step not in corrupted
    d = inbox.link_stats()[0]
    assert d["corrupted"] == len(corrupted) and d["corrupt_undetected"] == 0 and inbox.rejected() == {}


# ---------------------------------------------------------------- membership: live senders, joiners, the dead


def test_take_and_missing_cover_the_live_senders_only():
    inbox = Inbox("run", 0, 4, {"delay_ms": 1.0}, RATE, 50)
    for m in range(11):
        for s in (1, 2, 3):
            inbox.deliver(encode_state("run", s, m, _x(s, m), 0.0, 0), 0)
    inbox.set_live((1, 3))
    assert inbox.missing(12) == [1, 3]  # state 11 of each live sender is due at 12; sender 2 is not waited for
    steps, xs, _ = inbox.take(11)
    assert steps == [10, 10] and xs == [_x(1, 10), _x(3, 10)]
    assert [d["src"] for d in inbox.link_stats()] == [1, 2, 3]  # statistics still cover every link


def test_a_late_joiner_is_not_waited_for_before_its_first_state():
    inbox = Inbox("run", 0, 2, {"delay_ms": 2.0}, RATE, 100, first_steps={1: 40})
    assert inbox.missing(30) == [] and inbox.missing(41) == []  # nothing of it before step 40 exists
    assert inbox.missing(42) == [1]  # its state 40 is usable at 42
    assert inbox.take(41) == ([-1], [0.0], [0.0])
    inbox.deliver(encode_state("run", 1, 40, 0.5, 0.1, 0), 0)
    assert inbox.missing(42) == [] and inbox.take(42) == ([40], [0.5], [0.1])


def test_first_missing_is_where_a_dead_senders_states_end():
    net = {"delay_ms": 1.0, "schedule": [{"start_s": 0.010, "end_s": 0.013, "loss": 100.0}]}
    inbox = Inbox("run", 0, 2, net, RATE, 100)
    for m in range(16):  # states 0 … 15 sent; 10, 11, 12 lost by the shim
        inbox.deliver(encode_state("run", 1, m, float(m), 0.0, 0), 0)
    inbox.mark_gone(1)
    inbox.deliver(encode_state("run", 1, 16, 16.0, 0.0, 0), 0)  # after the notice: dropped
    assert inbox.gone() == [1] and inbox.rejected()["after_gone"] == 1
    assert inbox.first_missing(1, 1) == 17  # update 17 needs state 16, which never came
    assert inbox.missing(16) == [] and inbox.missing(17) == [1]  # still waited for until the peer drops it
    assert inbox.first_missing(1, 20) == 20


def test_a_constant_link_needs_no_arrays_and_acts_as_the_schedule():
    """The closed form of a constant link (no per-message arrays, whatever the duration) gives what
    the schedule path gives; the same conditions with a schedule entry after the run take that path."""
    n_steps = 3000
    plain = Inbox("run", 0, 3, {"delay_ms": 3.0}, RATE, n_steps, first_steps={2: 700})
    general = Inbox(
        "run",
        0,
        3,
        {"delay_ms": 3.0, "schedule": [{"start_s": 99.0, "loss": 50.0}]},  # after the run: no effect
        RATE,
        n_steps,
        first_steps={2: 700},
    )
    assert all(link.sched is None for link in plain._links.values())
    assert all(link.sched is not None for link in general._links.values())
    rng = np.random.default_rng(5)
    for k in range(1, n_steps + 1):
        for s in (1, 2):
            m = k - 1
            if s == 1 or m >= 700:
                payload = encode_state("run", s, m, _x(s, m), 0.5, 0)
                for inbox in (plain, general):
                    inbox.deliver(payload, 0)
        if rng.random() < 0.01:  # a repeat now and then: rejected by both
            for inbox in (plain, general):
                inbox.deliver(encode_state("run", 1, k - 1, 0.0, 0.0, 0), 0)
        assert plain.missing(k) == general.missing(k)
        assert plain.take(k) == general.take(k)
    assert plain.link_stats() == general.link_stats()
    assert plain.rejected() == general.rejected()


def test_delay_statistics_are_numpy_s():
    from haptic_coop.network.shim.inbox import DelayStats

    rng = np.random.default_rng(1)
    delays = np.round(rng.gamma(4.0, 0.7, 5000), 3)  # whole µs, as the stats keep them
    stats = DelayStats()
    for d in delays:
        stats.add(float(d))
    assert stats.mean() == pytest.approx(delays.mean(), rel=1e-12)
    assert stats.std() == pytest.approx(delays.std(), rel=1e-9)
    for q in (0, 50, 90, 99, 100):
        assert stats.percentile(q) == pytest.approx(np.percentile(delays, q), abs=1e-9)


@pytest.mark.parametrize("network", [{"delay_ms": 5.0}, ROUGH], ids=["constant", "rough"])
def test_a_batch_is_its_states_delivered_one_by_one(network):
    """deliver_all of a batch (with a forged part and a repeat in it) leaves the inbox exactly as
    delivering its parts alone does: the same takes, link statistics and rejections."""
    n_steps = 1000
    alone = Inbox("run", 0, 3, network, RATE, n_steps)
    batched = Inbox("run", 0, 3, network, RATE, n_steps)
    for first in range(0, n_steps + 1, 5):
        for s in (1, 2):
            parts = [encode_state("run", s, m, _x(s, m), 0.5, 0) for m in range(first, min(first + 5, n_steps + 1))]
            parts.append(encode_state("other-run", s, first, 0.0, 0.0, 0))  # forged: rejected, the rest kept
            parts.append(parts[0])  # a repeat
            for p in parts:
                alone.deliver(p, 0)
            assert batched.deliver_all(encode_batch(parts), 0) == (len(parts), [decode_state(p) for p in parts[:-2]])
        k = first + 1
        assert alone.missing(k) == batched.missing(k)
        assert alone.take(k) == batched.take(k)
    assert alone.link_stats() == batched.link_stats()
    assert alone.rejected() == batched.rejected() and alone.rejected()["repeated"] > 0
    assert batched.deliver_all(b"\xc1garbage", 0) == (1, [])
    assert batched.rejected()["bad_batch"] == 1
