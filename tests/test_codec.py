"""network.codec: round trip, checksum, exact size, strict validation, and nothing but CodecError on junk."""

from __future__ import annotations

import math
import zlib

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic_coop.network.wire.codec import (
    BATCH_TAG,
    CHECKSUM_BYTES,
    MAX_BATCH,
    MAX_RUN_ID_CHARS,
    MAX_SIZE,
    VERSION,
    CodecError,
    StateMessage,
    decode_state,
    encode_batch,
    encode_state,
    split_batch,
    state_size,
)
from haptic_coop.network.wire.keys import RUN_ID


def sealed(body: bytes) -> bytes:
    """``body`` with a valid CRC-32 trailer, as the encoder writes it (so the decoder's later checks run)."""
    return body + zlib.crc32(body).to_bytes(CHECKSUM_BYTES, "little")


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
    _check(sealed(data))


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
    _check(sealed(data))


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
    _check(sealed(msgpack.packb(fields)))


def test_each_rule_is_enforced():
    ok = [VERSION, "run", 1, 2, 0.5, -0.5, 123]
    assert decode_state(sealed(msgpack.packb(ok))) == StateMessage("run", 1, 2, 0.5, -0.5, 123)
    with pytest.raises(CodecError) as e:
        decode_state(msgpack.packb(ok))  # no checksum
    assert e.value.reason == "bad_checksum"

    def bad(i, value, reason):
        f = list(ok)
        f[i] = value
        with pytest.raises(CodecError) as e:
            decode_state(sealed(msgpack.packb(f)))
        assert e.value.reason == reason

    bad(0, 1, "wrong_version")  # version 1 had no checksum
    bad(0, 2 if VERSION != 2 else 3, "wrong_version")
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
    body = good[:-CHECKSUM_BYTES]
    for data, reason in (
        (sealed(body + b"\x00"), "trailing_bytes"),
        (good + b"\x00", "bad_checksum"),
        (good[:-3], "bad_checksum"),
        (sealed(body[:-3]), "undecodable"),
        (b"", "undecodable"),
        (good[:CHECKSUM_BYTES], "undecodable"),
        (sealed(msgpack.packb(ok[:6])), "wrong_length"),
        (sealed(msgpack.packb(ok + [0])), "wrong_length"),
        (sealed(msgpack.packb({"a": 1})), "not_array"),
        (b"\x00" * 300, "too_large"),
        (sealed(b"\xc7\x03\xff\x00\x00\x00"), "undecodable"),  # a malformed timestamp ext
        (sealed(b"\x97" + b"\xd6\xff\x00\x00\x00\x00" * 7), "wrong_version"),
    ):
        with pytest.raises(CodecError) as e:
            decode_state(data)
        assert e.value.reason == reason
    with pytest.raises(CodecError):
        decode_state("not bytes")


def test_encode_accepts_numpy_scalars():
    import numpy as np

    assert decode_state(encode_state("r", 0, 1, np.float64(0.25), np.float64(1.5), 7)).x_copy == 0.25


def test_checksum_catches_every_single_bit_flip():
    """The shim's ``corrupt`` flips one bit; every one of them, in any field or the trailer, is caught."""
    good = encode_state("run-1", 2, 300, 0.125, -3.5, 1_700_000_000_000_000_000)
    for bit in range(8 * len(good)):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CodecError) as e:
            decode_state(bytes(bad))
        assert e.value.reason == "bad_checksum", bit


@pytest.mark.parametrize("run_chars", [1, 30, 31, 32, 63, MAX_RUN_ID_CHARS])
def test_state_size_is_the_encoded_length(run_chars):
    """state_size (what the shim's rate and slot count) is the payload's true length, at every msgpack int boundary."""
    run = "r" * run_chars
    ints = [0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32]
    for sender in ints[:8]:
        for step in ints:
            payload = encode_state(run, min(sender, 2**31 - 1), step, 0.1, -0.2, 1_700_000_000_000_000_000)
            assert int(state_size(run_chars, min(sender, 2**31 - 1), step)) == len(payload), (sender, step)
    steps = [0, 127, 128, 70_000]
    assert list(state_size(run_chars, 3, steps)) == [len(encode_state(run, 3, k, 0.0, 0.0, 2**40)) for k in steps]


def test_max_run_id_chars_is_the_keys_rule():
    assert RUN_ID.fullmatch("a" * MAX_RUN_ID_CHARS) and not RUN_ID.fullmatch("a" * (MAX_RUN_ID_CHARS + 1))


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


@given(
    st.lists(
        st.tuples(run_ids, st.integers(0, 2**31 - 1), st.integers(0, 2**62), finite, finite, st.integers(0, 2**64 - 1)),
        min_size=1,
        max_size=MAX_BATCH,
    )
)
def test_a_batch_carries_its_states_unchanged(states):
    payloads = [encode_state(*s) for s in states]
    assert all(p[:1] != BATCH_TAG for p in payloads)  # no state message can be taken for a batch
    batch = encode_batch(payloads)
    assert batch[:1] == BATCH_TAG
    assert split_batch(batch) == payloads
    assert [decode_state(p) for p in split_batch(batch)] == [StateMessage(*s) for s in states]
    with pytest.raises(CodecError):
        decode_state(batch)  # a batch is not a state: only split_batch opens it


def test_the_largest_batch_is_a_batch():
    """MAX_BATCH parts of MAX_SIZE bytes each: msgpack writes each with a 3-byte bin16 header
    (and the array with a 3-byte array16 header), so the size bound must allow for them."""
    parts = [bytes([k]) * MAX_SIZE for k in range(MAX_BATCH)]
    batch = encode_batch(parts)
    assert len(batch) == 1 + 3 + MAX_BATCH * (3 + MAX_SIZE)  # msgpack's own arithmetic
    assert split_batch(batch) == parts
    with pytest.raises(CodecError):
        split_batch(batch + b"\x00")


def test_malformed_batches_are_rejected_whole():
    good = encode_state("run", 1, 2, 0.5, -0.5, 123)
    for data in (
        good,  # not a batch
        BATCH_TAG,  # nothing in it
        BATCH_TAG + msgpack.packb([]),
        BATCH_TAG + msgpack.packb([good] * (MAX_BATCH + 1)),
        BATCH_TAG + msgpack.packb([good, "text"]),
        BATCH_TAG + msgpack.packb([good, b"x" * (MAX_SIZE + 1)]),
        BATCH_TAG + msgpack.packb({"a": good}),
        BATCH_TAG + msgpack.packb([good]) + b"\x00",  # trailing bytes
        BATCH_TAG + b"\xc1\xc1",
    ):
        with pytest.raises(CodecError) as e:
            split_batch(data)
        assert e.value.reason == "bad_batch", data


@settings(max_examples=300)
@given(st.binary(max_size=400))
def test_arbitrary_batches_raise_only_codec_error(data):
    try:
        parts = split_batch(BATCH_TAG + data)
    except CodecError:
        return
    assert 1 <= len(parts) <= MAX_BATCH and all(type(p) is bytes and len(p) <= MAX_SIZE for p in parts)
