"""Wire format of a state message: one msgpack array and a CRC-32, sent every step by every peer.

    [version, run_id, sender, step, x_copy, v_copy, send_ns] crc32          version 2
    [version, run_id, sender, step, [f_0, f_1, …], send_ns] crc32            version 3

version   int, :data:`VERSION` (2); a receiver rejects any other
run_id    str, the run's id (:func:`network.keys.check_run_id` rules: 1-64 of [A-Za-z0-9_-])
sender    int >= 0, the sending peer's index
step      int >= 0, k: the message carries the state *after* update k (k = 0: initial state)
x_copy    float, x_O of the sender's SVO copy [m]
v_copy    float, ẋ_O [m/s]
send_ns   int >= 0, the sender's clock when encoded (peer.process.clock.now_ns: monotonic on the Unix epoch) [ns]
crc32     4 bytes, little-endian: zlib.crc32 of the msgpack bytes before it (so the CRC-32 of
          the whole message is the constant residue 0x2144DF1C: one call checks it)

Version 3 (:func:`encode_vector`) carries what a scheme's message holds (peer.model.schemes:
``message_fields``) as one msgpack array of floats in place of x_copy and v_copy. A scheme that
sends every receiver its own values (``per_receiver``, e.g. ``wave``: one wave per line) puts one
pair per receiver in it, in receiver order, 2·N floats, the sender's own pair 0.0; a receiver
reads the pair at its own index (:func:`decode_state`'s ``slot``), which it gets as x_copy and
v_copy of the :class:`StateMessage`. The shim decides per directed link as for version 2, so a
message the shim loses on link i→j loses exactly j's pair. A receiver expects the one version its
scheme sends (``slot`` None: version 2) and rejects the other (``wrong_length``: version 2 has 7
fields, version 3 has 6; ``wrong_version`` for any other version number). The vector holds an
even number of floats, at least up to the receiver's own pair.

About 40-110 bytes (:func:`state_size` gives the exact length). The checksum is there for
the shim's ``corrupt`` (as UDP and TCP have one): a receiver that flips a bit of a payload
the shim marked corrupted finds it out here, since a CRC-32 detects every single-bit error.
Decoding is strict, because the receiver must never use a bad message: the checksum
first, then exactly seven fields; ints must be msgpack ints (a bool is not an int, a float
is not an int); x and v must be msgpack floats (an int is not accepted), any IEEE double:
inf and NaN are what a diverged model computes, and the reference computes them too, so
they travel like any state (rejecting them would stall a lockstep run on its first
overflow and hide the divergence in realtime); no trailing bytes; at most
:data:`MAX_SIZE` bytes (version 3: :data:`MAX_VECTOR_SIZE`). Anything else raises :class:`CodecError`, and only that.

A transport message is one state message, or a *batch* of them (:func:`encode_batch`: the
byte 0xc1, which msgpack never uses, then a msgpack array of up to :data:`MAX_BATCH`
payloads): a lockstep peer with a delay of d >= 2 steps computes several states between
two waits and sends them in one put. Each payload of a batch is a complete state message,
decoded, checked and shimmed on its own, exactly as if it had come alone.
"""

from __future__ import annotations

import struct
import threading
import zlib
from typing import NamedTuple, Sequence

import msgpack
import numpy as np

from haptic_coop.network.wire.keys import RUN_ID

VERSION = 2  # 2: the CRC-32 trailer
VECTOR_VERSION = 3  # 3: a vector of floats in place of (x_copy, v_copy)
MAX_VECTOR = 2 * 256  # floats in a version 3 message: a pair per receiver, at most 256 users
MAX_SIZE = 256  # bytes; a valid version 2 message is ~40-110 bytes
CHECKSUM_BYTES = 4
_CRC_RESIDUE = 0x2144DF1C  # zlib.crc32(body + crc32(body) little-endian), for every body
_crc_bytes = struct.Struct("<I").pack
MAX_RUN_ID_CHARS = 64  # network.wire.keys.RUN_ID (tests/test_codec.py holds the two together)
# The longest version 3 message: array, version, run id (str8 header), sender (uint32), step
# (uint64), the vector (array16 header, 9 bytes a float), send_ns (uint64), the CRC-32.
MAX_VECTOR_SIZE = 1 + 1 + 2 + MAX_RUN_ID_CHARS + 5 + 9 + 3 + 9 * MAX_VECTOR + 9 + 4
_UINT64_MAX = 2**64 - 1
# A transport message that starts with this byte is a batch of state payloads. msgpack never
# uses 0xc1, so no state message (a msgpack array) starts with it.
BATCH_TAG = b"\xc1"
MAX_BATCH = 64  # payloads in one batch at most


# The largest batch: the tag, msgpack's array header (array16: 3 bytes) and every part with its
# bin header (bin16 for 256 bytes and more: 3 bytes).
def _max_batch_bytes(max_part: int) -> int:
    return 1 + 3 + MAX_BATCH * (3 + max_part)


_SENDER_MAX = 2**31 - 1
_STEP_MAX = 2**62
_crc32 = zlib.crc32
_unpackb = msgpack.unpackb
_last_run_id = [""]  # the last run id that passed the check (a str: compared, never matched twice)


class CodecError(ValueError):
    """A payload that is not a valid state message; ``reason`` is a short tag for counters."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class StateMessage(NamedTuple):
    run_id: str
    sender: int
    step: int
    x_copy: float  # [m]
    v_copy: float  # [m/s]
    send_ns: int  # the sender's clock (peer.process.clock.now_ns) [ns]


_tuple_new = tuple.__new__  # StateMessage without its generated __new__'s call (the decoder's hot path)


_packers = threading.local()  # one msgpack.Packer per thread (packb builds a new one per call)


def encode_state(run_id: str, sender: int, step: int, x_copy: float, v_copy: float, send_ns: int) -> bytes:
    """The payload of one state message (< 1 µs; any thread may call it: each has its own Packer).

    Arguments are not validated (the hot path);
    ``float()`` makes numpy scalars and ints travel as msgpack floats."""
    try:
        pack = _packers.pack
    except AttributeError:
        pack = _packers.pack = msgpack.Packer().pack
    body = pack((VERSION, run_id, sender, step, float(x_copy), float(v_copy), send_ns))
    return body + _crc_bytes(_crc32(body))


def encode_vector(run_id: str, sender: int, step: int, values: Sequence[float], send_ns: int) -> bytes:
    """The payload of one version 3 state message: ``values``, at most :data:`MAX_VECTOR` floats
    (``float()`` of each: numpy scalars travel as msgpack floats). Not validated (the hot path)."""
    try:
        pack = _packers.pack
    except AttributeError:
        pack = _packers.pack = msgpack.Packer().pack
    body = pack((VECTOR_VERSION, run_id, sender, step, [float(v) for v in values], send_ns))
    return body + _crc_bytes(_crc32(body))


def encode_batch(payloads: Sequence[bytes]) -> bytes:
    """Several state payloads in one transport message: :data:`BATCH_TAG`, then a msgpack array
    of them (bin). A lockstep peer that runs ahead of its neighbours (a delay of d >= 2 steps)
    sends the states it computed between two waits together (peer.process.loops.Site.publish)."""
    return BATCH_TAG + msgpack.packb(list(payloads), use_bin_type=True)


def split_batch(data: bytes, max_part: int = MAX_SIZE) -> list[bytes]:
    """The state payloads in a batch (:func:`encode_batch`); each is then decoded on its own
    (:func:`decode_state`). Raises :class:`CodecError` (``bad_batch``) unless ``data`` is a
    batch of 1 … :data:`MAX_BATCH` payloads of at most ``max_part`` bytes each (:data:`MAX_SIZE`;
    :data:`MAX_VECTOR_SIZE` for version 3 messages)."""
    if data[:1] != BATCH_TAG or len(data) > _max_batch_bytes(max_part):
        raise CodecError("bad_batch", "not a batch" if data[:1] != BATCH_TAG else f"{len(data)} bytes")
    try:
        parts = _unpackb(data[1:], raw=False, use_list=True)
    except Exception as exc:  # noqa: BLE001 — msgpack raises many kinds
        raise CodecError("bad_batch", type(exc).__name__) from None
    if type(parts) is not list or not 1 <= len(parts) <= MAX_BATCH:
        raise CodecError("bad_batch", "not an array of 1 … MAX_BATCH payloads")
    for part in parts:
        if type(part) is not bytes or len(part) > max_part:
            raise CodecError("bad_batch", f"a part is not a payload of at most {max_part} bytes")
    return parts


def _uint_size(v: np.ndarray) -> np.ndarray:
    """Bytes msgpack takes for non-negative ints: positive fixint, uint8, uint16, uint32, uint64."""
    return np.select([v < 128, v < 256, v < 65536, v < 2**32], [1, 2, 3, 5], 9)


def state_size(run_id_chars: int, sender, step) -> np.ndarray:
    """Exact length [bytes] of :func:`encode_state`'s payload for a run id of ``run_id_chars``
    characters, elementwise over ``sender`` and ``step``, with a send_ns on the Unix epoch
    (>= 2^32 ns, so 9 bytes, like every peer's clock)."""
    str_header = 1 if run_id_chars < 32 else 2  # fixstr, then str8 (a run id is at most 64 characters)
    fixed = 1 + 1 + str_header + run_id_chars + 9 + 9 + 9 + CHECKSUM_BYTES  # array, version, id, x, v, ns, crc
    sender, step = np.asarray(sender, dtype=np.int64), np.asarray(step, dtype=np.int64)
    return fixed + _uint_size(sender) + _uint_size(step)


def _int(value, name: str, hi: int = _UINT64_MAX) -> int:
    if type(value) is not int:  # excludes bool (a subclass of int)
        raise CodecError("wrong_type", f"{name} must be an int, got {type(value).__name__}")
    if not 0 <= value <= hi:
        raise CodecError("out_of_range", f"{name} = {value}")
    return value


def _float(value, name: str) -> float:
    if type(value) is not float:
        raise CodecError("wrong_type", f"{name} must be a float, got {type(value).__name__}")
    return value


def decode_state(data: bytes, slot: int | None = None) -> StateMessage:
    """Parse and validate one payload. Raises :class:`CodecError` (only) for anything malformed.

    ``slot`` None: a version 2 message; an int: a version 3 one, whose pair at ``slot`` (floats
    2·slot and 2·slot + 1 of its vector) comes back as x_copy and v_copy."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CodecError("not_bytes", type(data).__name__)
    if len(data) > (MAX_SIZE if slot is None else MAX_VECTOR_SIZE):
        raise CodecError("too_large", f"{len(data)} bytes")
    if len(data) <= CHECKSUM_BYTES:
        raise CodecError("undecodable", f"{len(data)} bytes")
    if _crc32(data) != _CRC_RESIDUE:
        raise CodecError("bad_checksum")
    try:
        obj = _unpackb(data[:-CHECKSUM_BYTES], raw=False, use_list=True, strict_map_key=True)
    except Exception as exc:  # msgpack raises many kinds (ExtraData, ValueError, UnicodeDecodeError, ...)
        reason = "trailing_bytes" if isinstance(exc, msgpack.ExtraData) else "undecodable"
        raise CodecError(reason, type(exc).__name__) from None
    if type(obj) is not list:
        raise CodecError("not_array", type(obj).__name__)
    if slot is not None:
        return _vector_message(obj, slot)
    if len(obj) != 7:
        raise CodecError("wrong_length", f"{len(obj)} fields")
    version, run_id, sender, step, x, v, send_ns = obj
    if type(version) is not int or version != VERSION:
        raise CodecError("wrong_version", repr(version)[:40])
    if run_id != _last_run_id[0]:  # (the hot path: one comparison)
        _accept_run_id(run_id)
    if (
        type(sender) is int
        and 0 <= sender <= _SENDER_MAX
        and type(step) is int
        and 0 <= step <= _STEP_MAX
        and type(x) is float
        and type(v) is float
        and type(send_ns) is int
        and 0 <= send_ns <= _UINT64_MAX
    ):
        return _tuple_new(StateMessage, (run_id, sender, step, x, v, send_ns))
    # Something is wrong: name the first field that is.
    return StateMessage(
        run_id,
        _int(sender, "sender", _SENDER_MAX),
        _int(step, "step", _STEP_MAX),
        _float(x, "x_copy"),
        _float(v, "v_copy"),
        _int(send_ns, "send_ns"),
    )


def _accept_run_id(run_id) -> None:
    """Every message of a run has the same id: a new one is checked once, then remembered (the
    last one that passed is not matched again). CodecError ``bad_run_id`` if it is not a run id."""
    if type(run_id) is not str or not RUN_ID.fullmatch(run_id):
        raise CodecError("bad_run_id", repr(run_id)[:80])
    _last_run_id[0] = run_id


def _vector_message(obj: list, slot: int) -> StateMessage:
    """A version 3 message's fields, checked as strictly as version 2's: every value a float."""
    if len(obj) != 6:
        raise CodecError("wrong_length", f"{len(obj)} fields")
    version, run_id, sender, step, values, send_ns = obj
    if type(version) is not int or version != VECTOR_VERSION:
        raise CodecError("wrong_version", repr(version)[:40])
    if run_id != _last_run_id[0]:
        _accept_run_id(run_id)
    if type(values) is not list or not 2 * slot + 2 <= len(values) <= MAX_VECTOR or len(values) % 2:
        raise CodecError("wrong_length", f"values must be an even list of {2 * slot + 2} … {MAX_VECTOR} floats")
    for v in values:
        if type(v) is not float:
            raise CodecError("wrong_type", f"values must be floats, got {type(v).__name__}")
    return StateMessage(
        run_id,
        _int(sender, "sender", _SENDER_MAX),
        _int(step, "step", _STEP_MAX),
        values[2 * slot],
        values[2 * slot + 1],
        _int(send_ns, "send_ns"),
    )
