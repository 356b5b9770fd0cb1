"""The recorder: every row a site records reaches its sink once, in order, with the values put in.

The truth here is the values each row was given, read back from the sink's frames with the
orchestrator's own parser (network.wire.control.parse_rows).
"""

from __future__ import annotations

import numpy as np

from haptic_coop.network.wire.control import parse_rows
from haptic_coop.peer.process.recorder import BUFFER_ROWS, Recorder, RowSink

N_USERS, INDEX = 4, 1


def _recorded(frames: list[bytes]) -> dict[str, np.ndarray]:
    """The sink's frames joined into whole columns, checked to follow one another without a gap."""
    chunks = [parse_rows(str(INDEX), f, N_USERS) for f in frames]
    starts = [c.start for c in chunks]
    assert starts == list(np.cumsum([0] + [len(c.arrays["t_ns"]) for c in chunks[:-1]]))
    return {name: np.concatenate([c.arrays[name] for c in chunks]) for name in chunks[0].arrays}


def _record(rec: Recorder, k: int) -> list[int]:
    """Row k as the loop writes it (peer.process.loops.Site.update); returns its used_step row."""
    r = rec.slot(k)
    rec.x_device[r], rec.v_device[r], rec.x_copy[r], rec.v_copy[r] = k + 0.1, k + 0.2, k + 0.3, k + 0.4
    rec.f_coupling[r], rec.f_coordination[r], rec.f_human[r] = -k - 0.5, -k - 0.6, -k - 0.7
    row = [-1] * N_USERS
    for c, j in enumerate(rec.others):
        rec.used_step[r][j] = row[j] = k - 1 - c
    rec.t_ns[r], rec.work_ns[r], rec.lateness_ns[r] = 1000 * k, 10 * k, 3 * k
    rec.steps_done = k
    return row


def test_every_row_reaches_the_sink_as_recorded_across_a_change_of_senders_and_a_full_buffer():
    frames: list[bytes] = []
    rec = Recorder(
        n_steps=900, n_users=N_USERS, index=INDEX, init=(0.0, 0.0, 0.0, 0.0), sink=RowSink(None, frames.append)
    )
    used = [[-1] * N_USERS]
    for k in range(1, 901):
        if k == 300:
            rec.others = [0, 3]  # a membership change: user 2 is no longer taken from
        used.append(_record(rec, k))
        if k < 500 and k % 97 == 0:  # the loop's flushes; from 500 on none: the full buffer flushes itself
            rec.flush()
    rec.flush()
    got = _recorded(frames)
    ks = np.arange(1, 901)
    assert len(got["t_ns"]) == 901
    for c, name in enumerate(("x_device", "v_device", "x_copy", "v_copy")):
        assert np.array_equal(got[name], np.r_[0.0, ks + (c + 1) / 10]), name
    for c, name in enumerate(("f_coupling", "f_coordination", "f_human")):
        assert np.array_equal(got[name], np.r_[0.0, -ks - (c + 5) / 10]), name
    assert np.array_equal(got["used_step"], np.array(used))
    assert np.array_equal(got["t_ns"][1:], 1000 * ks)
    assert np.array_equal(got["work_ns"][1:], 10 * ks) and np.array_equal(got["lateness_ns"][1:], 3 * ks)


def test_a_row_never_written_is_empty():
    frames: list[bytes] = []
    rec = Recorder(n_steps=BUFFER_ROWS, n_users=N_USERS, index=INDEX, init=None, sink=RowSink(None, frames.append))
    _record(rec, 0)
    rec.slot(1)  # an idle step: a row, but no state
    rec.steps_done = 1
    _record(rec, 2)
    rec.flush()
    got = _recorded(frames)
    assert np.isnan(got["x_copy"][1]) and np.isnan(got["f_human"][1])
    assert list(got["used_step"][1]) == [-1] * N_USERS and got["t_ns"][1] == 0
    assert got["x_copy"][2] == 2.3 and list(got["used_step"][2]) == [1, -1, 0, -1]


def test_rows_sent_while_the_orchestrator_is_away_are_held_and_sent_again_with_those_just_before():
    away = {"now": False}
    sent: list[bytes] = []
    sink = RowSink(None, sent.append, away=lambda: away["now"])
    sink.write(b"a")
    sink.write(b"b")  # published, and kept: the link that took them may be lost with the orchestrator
    away["now"] = True
    sink.write(b"c")
    sink.write(b"d")
    assert sent == [b"a", b"b"] and sink.held == 4
    sink.release()  # still away: nothing
    assert sent == [b"a", b"b"]
    away["now"] = False
    sink.write(b"e")  # back: what it may have missed, in order, then the new one
    assert sent == [b"a", b"b", b"a", b"b", b"c", b"d", b"e"] and sink.held == 0
    away["now"] = True  # gone again after the loop ended: release() alone carries them over
    sink.release()
    away["now"] = False
    sink.release()
    assert sent[7:] == [b"a", b"b", b"c", b"d", b"e"]  # all of the last RECENT_S
