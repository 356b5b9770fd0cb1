"""network.codec: round trip, strict validation, and nothing but CodecError on junk."""

from __future__ import annotations

import math
import time

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from network.wire.codec import VERSION, CodecError, StateMessage, decode_state, encode_state

run_ids = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False)


@given(run_ids, st.integers(0, 2**31 - 1), st.integers(0, 2**62), finite, finite, st.integers(0, 2**64 - 1))
def test_round_trip(run_id, sender, step, x, v, t_ns):
    msg = decode_state(encode_state(run_id, sender, step, x, v, t_ns))
    assert msg == StateMessage(run_id, sender, step, x, v, t_ns)
    assert isinstance(msg, StateMessage)


def _check(data):
    try:
        msg = decode_state(data)
    except CodecError:
        return
    assert isinstance(msg, StateMessage)
    assert type(msg.sender) is int and type(msg.step) is int and type(msg.send_ns) is int
    assert type(msg.x_copy) is float and type(msg.v_copy) is float


@settings(max_examples=300)
@given(st.binary(max_size=300))
def test_arbitrary_bytes(data):
    _check(data)


msgpack_objects = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**64), 2**64 - 1)
    | st.floats()
    | st.text(max_size=70)
    | st.binary(max_size=20)
    | st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=12)),
    lambda inner: st.lists(inner, max_size=8) | st.dictionaries(st.text(max_size=5), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300)
@given(msgpack_objects)
def test_arbitrary_msgpack_objects(obj):
    try:
        data = msgpack.packb(obj)
    except (OverflowError, ValueError, TypeError):
        return
    _check(data)


@settings(max_examples=300)
@given(
    st.lists(
        st.one_of(
            st.just(VERSION),
            run_ids,
            st.integers(-2, 2**64 - 1),
            st.booleans(),
            st.floats(),
            st.none(),
            st.text(max_size=3),
        ),
        min_size=5,
        max_size=9,
    )
)
def test_near_miss_arrays(fields):
    _check(msgpack.packb(fields))


def test_each_rule_is_enforced():
    ok = [VERSION, "run", 1, 2, 0.5, -0.5, 123]
    assert decode_state(msgpack.packb(ok)) == StateMessage("run", 1, 2, 0.5, -0.5, 123)

    def bad(i, value, reason):
        f = list(ok)
        f[i] = value
        with pytest.raises(CodecError) as e:
            decode_state(msgpack.packb(f))
        assert e.value.reason == reason

    bad(0, 2, "wrong_version")
    bad(0, True, "wrong_version")
    bad(1, "a/b", "bad_run_id")
    bad(1, "run\n", "bad_run_id")
    bad(1, b"run", "bad_run_id")
    bad(2, True, "wrong_type")  # bool is not an int
    bad(2, 1.0, "wrong_type")
    bad(2, -1, "out_of_range")
    bad(3, False, "wrong_type")
    bad(4, 1, "wrong_type")  # an int is not a float
    bad(6, -5, "out_of_range")
    good = encode_state("run", 1, 2, 0.5, -0.5, 123)
    for data, reason in (
        (good + b"\x00", "trailing_bytes"),
        (good[:-3], "undecodable"),
        (b"", "undecodable"),
        (msgpack.packb(ok[:6]), "wrong_length"),
        (msgpack.packb(ok + [0]), "wrong_length"),
        (msgpack.packb({"a": 1}), "not_array"),
        (b"\x00" * 300, "too_large"),
        (b"\xc7\x03\xff\x00\x00\x00", "undecodable"),  # a malformed timestamp ext
        (b"\x97" + b"\xd6\xff\x00\x00\x00\x00" * 7, "wrong_version"),
    ):
        with pytest.raises(CodecError) as e:
            decode_state(data)
        assert e.value.reason == reason
    with pytest.raises(CodecError):
        decode_state("not bytes")


def test_encode_is_cheap_and_accepts_numpy_scalars():
    import numpy as np

    assert decode_state(encode_state("r", 0, 1, np.float64(0.25), np.float64(1.5), 7)).x_copy == 0.25
    n = 20_000
    t0 = time.perf_counter()
    for k in range(n):
        encode_state("run-id", 3, k, 0.1, 0.2, 1_700_000_000_000_000_000)
    per_us = (time.perf_counter() - t0) / n * 1e6
    assert per_us < 20, per_us  # ~1 µs; slack for shared cores


@settings(max_examples=200)
@given(
    st.one_of(
        st.none(),
        st.integers(),
        st.floats(),
        st.text(max_size=20),
        st.lists(st.integers(), max_size=3),
        st.binary(max_size=300).map(bytearray),
        st.binary(max_size=300).map(memoryview),
    )
)
def test_any_python_object_raises_only_codec_error(obj):
    """Not only bytes: whatever a transport (or a bug) hands decode_state."""
    _check(obj)


@given(run_ids, st.integers(0, 2**31 - 1), st.integers(0, 2**62), finite, finite, st.integers(0, 2**64 - 1), st.data())
def test_truncated_and_extended_messages(run_id, sender, step, x, v, t_ns, data):
    good = encode_state(run_id, sender, step, x, v, t_ns)
    cut = data.draw(st.integers(0, len(good) - 1))
    with pytest.raises(CodecError):
        decode_state(good[:cut])
    with pytest.raises(CodecError):
        decode_state(good + data.draw(st.binary(min_size=1, max_size=8)))


def test_diverged_states_travel():
    """inf and NaN are states a diverged model computes (and the reference too): carried, not rejected."""
    inf = decode_state(encode_state("run", 1, 2, float("inf"), float("-inf"), 3))
    assert inf.x_copy == float("inf") and inf.v_copy == float("-inf")
    assert math.isnan(decode_state(encode_state("run", 1, 2, float("nan"), 0.0, 3)).x_copy)
