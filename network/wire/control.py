"""The control protocol between the orchestrator and its peers: one home for both sides.

Key expressions are in :mod:`network.wire.keys`; what travels on them is built and parsed
here, so a field name, a phase or an array layout is written once. Every parser is strict:
anything but the exact shape raises :class:`ProtocolError` (and only that) with a short
``reason`` for counters, so garbage on a key can neither crash nor steer a process.

Messages (JSON unless said otherwise):

=================  ==========================  ===============================================
key                direction                   body
=================  ==========================  ===============================================
``config``         orchestrator → peer (query)  the resolved config
``join/<i>``       peer → orchestrator (query)  :func:`join_message`; reply :func:`join_reply`
``ctl/start``      orchestrator → peers         ``{"start_ns": t}``: step 0 at t (peer clock, ns)
``ctl/stop``       orchestrator → peers         ``{}``: end the loop now, keep the trace
``ctl/exit``       orchestrator → peers         ``{}``: end the process
``ctl/gone``       orchestrator → peers         ``{"peer": j, "last_step": s}``: peer j died; every
                                               survivor drops it from a step of its own choosing
                                               (docs/scenarios.md) and reports it as ``dropped``
``status/<i>``     peer → orchestrator          :func:`status_message`, ~10 Hz (with x_O, ẋ_O)
``rows/<i>``       peer → orchestrator          msgpack :func:`rows_message`: recorded rows
``trace/<i>``      peer → orchestrator (query)  msgpack :func:`trace_message`: the whole result
=================  ==========================  ===============================================

Every message has an exact schema: the required fields with their types, the optional
ones, nothing else (a field too many is as wrong as one missing). :func:`config_digest`
names a resolved config: it travels in the join, in every status and in the trace, so
a process running another config is told apart (and refused) instead of mixed in.
"""

from __future__ import annotations

import hashlib
import json
import math
from enum import IntEnum
from typing import Any, Iterable, Mapping, NamedTuple

import msgpack
import numpy as np

# A peer's phases, in the order it goes through them ("failed": its loop raised; "diverged": its
# state left the finite range, peer.model.divergence, and its loop ended there).
PHASES = ("joining", "ready", "running", "done", "stopped", "failed", "diverged")
# The liveliness token name of the orchestrator (peers' are their indices).
ORCHESTRATOR = "orchestrator"
# A peer's local poke on svo/wake<i>: unblocks its loop thread's blocking recv(); never a state.
WAKE = b"\x00wake"
# The per-step columns a peer records and streams, in this order: (name, dtype, unit).
STREAM_COLUMNS = (
    ("x_device", "f8", "m"),  # x_HD
    ("v_device", "f8", "m/s"),  # ẋ_HD
    ("x_copy", "f8", "m"),  # x_O
    ("v_copy", "f8", "m/s"),  # ẋ_O
    ("f_coupling", "f8", "N"),  # F_VC
    ("f_coordination", "f8", "N"),  # F_T
    ("f_human", "f8", "N"),  # F_h (a profile's force, or a hand's spring-damper force)
    ("used_step", "i8", "step"),  # (rows, N): step of each site's state used; -1 none yet / own column
    ("t_ns", "i8", "ns"),  # when the row's work started (peer clock)
    ("work_ns", "i8", "ns"),  # take + step + publish
    ("lateness_ns", "i8", "ns"),  # how late the update started after its deadline (realtime; 0 in lockstep)
    # a device that is read (peer.device), at every update: the read's sequence number and time stamp
    # (the device's monotonic clock), the force written to it (after the limit and the ramp) and the
    # force it reports applied; 0, 0, NaN, NaN for the model's device
    ("device_seq", "i8", "count"),
    ("device_t_ns", "i8", "ns"),
    ("f_commanded", "f8", "N"),
    ("f_applied", "f8", "N"),
)
STREAM_FIELDS = tuple(name for name, _, _ in STREAM_COLUMNS)
UNITS = {name: unit for name, _, unit in STREAM_COLUMNS}
# The physical columns, one per user in a run's Trace, trace.npz and trace.csv.
SITE_COLUMNS = STREAM_FIELDS[:7]
# A start time further than this from the receiver's clock is not believed [ns].
START_SKEW_LIMIT_NS = 60_000_000_000


class PeerExit(IntEnum):
    """Exit statuses of a peer process (the orchestrator reads them; its own are orchestrator.status)."""

    OK = 0  # the loop ran (to the end, or until told to stop) and the trace was served
    ERROR = 1  # an error: session, config, the loop
    USAGE = 2  # bad command line
    ORPHANED = 10  # the orchestrator went away (the launching process died, or its token stayed away too long)
    REFUSED = 11  # the orchestrator refused this peer's join (index taken, another config)


class ProtocolError(ValueError):
    """A message that does not have the protocol's exact shape; ``reason`` is a short tag for counters."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _json(payload: bytes) -> dict:
    try:
        body = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        raise ProtocolError("undecodable") from None
    if not isinstance(body, dict):
        raise ProtocolError("not_an_object", type(body).__name__)
    return body


def _encode(body: Mapping[str, Any]) -> bytes:
    return json.dumps(body, separators=(",", ":")).encode()


def _int(body: Mapping[str, Any], key: str, lo: int = 0, hi: int = 2**63 - 1) -> int:
    value = body.get(key)
    if type(value) is not int or not lo <= value <= hi:  # a bool is not an int here
        raise ProtocolError("bad_field", f"{key}={value!r}"[:80])
    return value


def _exact(body: Mapping[str, Any], required: frozenset[str], optional: frozenset[str] = frozenset()) -> None:
    """Exactly the ``required`` fields, plus any of the ``optional`` ones, and nothing else."""
    keys = set(body)
    if not required <= keys:
        raise ProtocolError("missing_field", ",".join(sorted(required - keys))[:80])
    if not keys <= required | optional:
        raise ProtocolError("unexpected_field", ",".join(sorted(keys - required - optional))[:80])


def _str(body: Mapping[str, Any], key: str, max_len: int = 256) -> str:
    value = body.get(key)
    if type(value) is not str or len(value) > max_len:
        raise ProtocolError("bad_field", f"{key}={value!r}"[:80])
    return value


def _ints(body: Mapping[str, Any], key: str, hi: int) -> list[int]:
    value = body.get(key)
    if type(value) is not list or any(type(v) is not int or not 0 <= v <= hi for v in value):
        raise ProtocolError("bad_field", f"{key}={value!r}"[:80])
    return value


def _finite_or_none(value: float | None) -> float | None:
    """A float for JSON: None for None and for NaN or ±inf (which JSON does not have)."""
    return None if value is None or not math.isfinite(value) else float(value)


def _number(body: Mapping[str, Any], key: str) -> float:
    value = body.get(key)
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ProtocolError("bad_field", f"{key}={value!r}"[:80])
    return float(value)


def config_digest(cfg: Mapping[str, Any]) -> str:
    """The digest of a resolved config [32 hex digits]: SHA-256 of its canonical JSON (sorted
    keys, no spaces). Floats print as their repr, which round-trips exactly, so the digest of
    a config sent as JSON is the digest of the config itself."""
    canonical = json.dumps(cfg, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(canonical.encode()).hexdigest()[:32]


def key_leaf(key_expr: Any) -> str:
    """The last chunk of a key expression: a peer index, a control verb, a token name."""
    return str(key_expr).rsplit("/", 1)[-1]


# ---------------------------------------------------------------- arrays


def pack_arrays(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """numpy arrays as msgpack-able {name: {dtype, shape, data}} (bytes, exact)."""
    return {
        name: {"dtype": a.dtype.str, "shape": list(a.shape), "data": np.ascontiguousarray(a).tobytes()}
        for name, a in arrays.items()
    }


def unpack_arrays(packed: Any) -> dict[str, np.ndarray]:
    """Inverse of :func:`pack_arrays`; ProtocolError for anything that is not exactly that."""
    if not isinstance(packed, dict):
        raise ProtocolError("bad_arrays", type(packed).__name__)
    out = {}
    for name, d in packed.items():
        try:
            dtype = np.dtype(d["dtype"])
            shape = [int(s) for s in d["shape"]]
            if dtype.kind not in "fiub" or len(d) != 3:
                raise ValueError("dtype")
            out[str(name)] = np.frombuffer(d["data"], dtype=dtype).reshape(shape).copy()
        except (KeyError, TypeError, ValueError) as exc:
            raise ProtocolError("bad_arrays", f"{name}: {type(exc).__name__}") from None
    return out


# ---------------------------------------------------------------- orchestrator → peers


def start_message(start_ns: int) -> bytes:
    return _encode({"start_ns": int(start_ns)})


_START = frozenset({"start_ns"})


def parse_start(payload: bytes, now_ns: int) -> int:
    """The common start time [ns]; rejected if more than a minute from ``now_ns``."""
    body = _json(payload)
    _exact(body, _START)
    t = _int(body, "start_ns")
    if abs(t - now_ns) > START_SKEW_LIMIT_NS:
        raise ProtocolError("start_skew", f"{(t - now_ns) / 1e9:+.3g} s")
    return t


def stop_message() -> bytes:
    return b"{}"


def exit_message() -> bytes:
    return b"{}"


def parse_empty(payload: bytes) -> None:
    """ctl/stop and ctl/exit carry ``{}``."""
    if _json(payload):
        raise ProtocolError("unexpected_field")


class Gone(NamedTuple):
    peer: int  # the index of the peer that died
    last_step: int  # its last step the orchestrator knew of


def gone_message(peer: int, last_step: int) -> bytes:
    return _encode({"peer": int(peer), "last_step": int(last_step)})


_GONE = frozenset({"peer", "last_step"})


def parse_gone(payload: bytes, n_users: int, receiver: int) -> Gone:
    body = _json(payload)
    _exact(body, _GONE)
    peer = _int(body, "peer", 0, n_users - 1)
    if peer == receiver:
        raise ProtocolError("gone_is_me")
    return Gone(peer, _int(body, "last_step", -1))


def config_message(cfg: Mapping[str, Any]) -> bytes:
    return json.dumps(cfg).encode()


def parse_config(payload: bytes) -> dict:
    return _json(payload)


# ---------------------------------------------------------------- the join (peer ↔ orchestrator)

_JOIN = frozenset({"index", "digest", "pid", "zid", "host"})
_JOIN_REPLY = frozenset({"accepted", "reason"})


class Join(NamedTuple):
    peer: int  # the index the peer asks for
    digest: str  # config_digest of the config it will run
    pid: int
    zid: str  # its Zenoh session id (the trace must come from this session)
    host: str


def join_message(index: int, digest: str, pid: int, zid: str, host: str) -> bytes:
    return _encode({"index": int(index), "digest": digest, "pid": int(pid), "zid": zid, "host": host})


def parse_join(key_expr: Any, payload: bytes, n_users: int) -> Join:
    """A join request whose index is its key's, in range, with a digest, a pid and a session id."""
    body = _json(payload)
    _exact(body, _JOIN)
    i = _int(body, "index", 0, n_users - 1)
    if key_leaf(key_expr) != str(i):
        raise ProtocolError("index_not_key", f"{i} on {key_leaf(key_expr)}")
    return Join(i, _str(body, "digest", 64), _int(body, "pid"), _str(body, "zid", 64), _str(body, "host", 256))


def join_reply(accepted: bool, reason: str | None = None) -> bytes:
    return _encode({"accepted": bool(accepted), "reason": reason})


def parse_join_reply(payload: bytes) -> tuple[bool, str | None]:
    """(accepted, why not)."""
    body = _json(payload)
    _exact(body, _JOIN_REPLY)
    if type(body["accepted"]) is not bool or not (body["reason"] is None or type(body["reason"]) is str):
        raise ProtocolError("bad_field", repr(body)[:80])
    return body["accepted"], body["reason"]


# ---------------------------------------------------------------- peers → orchestrator


def status_message(
    *,
    index: int,
    phase: str,
    pid: int,
    step: int,
    n_steps: int,
    misses: int,
    sent: int,
    received: int,
    seen: list[int],
    gone: list[int],
    digest: str,
    dropped: Mapping[str, int],
    x_copy: float | None,
    v_copy: float | None,
    **extra: Any,
) -> bytes:
    """A peer's status: phase, progress, its copy's newest state and loop health.

    ``x_copy`` [m], ``v_copy`` [m/s]: the state x_O, ẋ_O of its SVO copy after update ``step``
    (None, sent as null, while the site holds no state: before its membership join, a late
    joiner's, after it leaves, or not finite; in the ``joining`` and ``ready`` phases of a site
    present from the start, its initial state, svo.x0_m); ``extra``: the optional fields of
    :data:`STATUS_OPTIONAL` (late_us_max [µs], error, waiting_for)."""
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, got {phase!r}")
    if not set(extra) <= STATUS_OPTIONAL:
        raise ValueError(f"unknown status fields {sorted(set(extra) - STATUS_OPTIONAL)}")
    body = {
        "index": index,
        "phase": phase,
        "pid": pid,
        "step": step,
        "n_steps": n_steps,
        "misses": misses,
        "sent": sent,
        "received": received,
        "seen": seen,
        "gone": gone,
        "dropped": dict(dropped),
        "digest": digest,
        "x_copy": _finite_or_none(x_copy),
        "v_copy": _finite_or_none(v_copy),
        **extra,
    }
    return _encode(body)


_STATUS = frozenset(
    {
        "index",
        "phase",
        "pid",
        "step",
        "n_steps",
        "misses",
        "sent",
        "received",
        "seen",
        "gone",
        "dropped",
        "digest",
        "x_copy",
        "v_copy",
    }
)
# late_us_max: worst lateness of the last 100 updates [µs]; error: why it failed or stopped;
# waiting_for: lockstep, the neighbours whose state it is blocked on right now.
STATUS_OPTIONAL = frozenset({"late_us_max", "error", "waiting_for"})


def parse_status(key_expr: Any, payload: bytes, n_users: int, digest: str | None = None) -> dict:
    """A status body of exactly the status fields, whose index matches its key, in range, with
    a known phase, counters that are integers and, if ``digest`` is given, that config digest."""
    body = _json(payload)
    _exact(body, _STATUS, STATUS_OPTIONAL)
    i = _int(body, "index", 0, n_users - 1)
    if key_leaf(key_expr) != str(i):
        raise ProtocolError("index_not_key", f"{i} on {key_leaf(key_expr)}")
    if body.get("phase") not in PHASES:
        raise ProtocolError("bad_phase", repr(body.get("phase"))[:40])
    for name in ("pid", "step", "n_steps", "misses", "sent", "received"):
        _int(body, name)
    if body["step"] > body["n_steps"]:
        raise ProtocolError("bad_field", f"step {body['step']} > n_steps {body['n_steps']}")
    for name in ("seen", "gone"):
        _ints(body, name, n_users - 1)
    _drops(body, n_users)
    if "waiting_for" in body:
        _ints(body, "waiting_for", n_users - 1)
    if "late_us_max" in body:
        _number(body, "late_us_max")
    for name in ("x_copy", "v_copy"):
        if body[name] is not None and not math.isfinite(_number(body, name)):
            raise ProtocolError("bad_field", f"{name}={body[name]!r}"[:80])
    if "error" in body and body["error"] is not None:
        _str(body, "error", 2000)
    theirs = _str(body, "digest", 64)
    if digest is not None and theirs != digest:
        raise ProtocolError("wrong_digest", theirs[:16])
    return body


def _drops(body: Mapping[str, Any], n_users: int) -> dict[str, int]:
    """``dropped``: {"<peer>": the first update run without it}, peers in range, steps >= 0."""
    value = body.get("dropped")
    if type(value) is not dict or not all(
        type(k) is str and k.isdigit() and int(k) < n_users and type(v) is int and v >= 0 for k, v in value.items()
    ):
        raise ProtocolError("bad_field", f"dropped={value!r}"[:80])
    return value


def rows_message(index: int, start: int, arrays: Mapping[str, np.ndarray]) -> bytes:
    """Rows ``start`` … of peer ``index``'s recorded columns (every one of :data:`STREAM_FIELDS`)."""
    return msgpack.packb({"index": index, "from": start, "arrays": pack_arrays(arrays)})


_ROWS = frozenset({"index", "from", "arrays"})


class Rows(NamedTuple):
    peer: int  # the sender's index
    start: int
    arrays: dict[str, np.ndarray]


def parse_rows(key_expr: Any, payload: bytes, n_users: int) -> Rows:
    """A rows chunk: exactly the stream columns, one row count, used_step of shape (rows, N)."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:  # noqa: BLE001 — msgpack raises many kinds
        raise ProtocolError("undecodable") from None
    rows = _rows_body(body, n_users)
    if key_leaf(key_expr) != str(rows.peer):
        raise ProtocolError("index_not_key")
    return rows


def parse_spool(data: bytes, n_users: int, index: int) -> list[Rows]:
    """The rows messages a peer appended to its spool file, in order; a truncated last frame (the
    peer was killed mid-write) is left out; any frame that is not peer ``index``'s is an error."""
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=max(len(data), 1))
    unpacker.feed(data)
    out: list[Rows] = []
    while True:
        try:
            body = unpacker.unpack()
        except msgpack.OutOfData:  # the end, or a last frame cut short
            return out
        except Exception:  # noqa: BLE001 — bytes that are no msgpack at all
            raise ProtocolError("undecodable") from None
        rows = _rows_body(body, n_users)
        if rows.peer != index:
            raise ProtocolError("index_not_file")
        out.append(rows)


def _rows_body(body: Any, n_users: int) -> Rows:
    if not isinstance(body, dict):
        raise ProtocolError("not_an_object")
    _exact(body, _ROWS)
    i = _int(body, "index", 0, n_users - 1)
    start = _int(body, "from")
    arrays = unpack_arrays(body.get("arrays"))
    if set(arrays) != set(STREAM_FIELDS) or len({len(a) for a in arrays.values()}) != 1:
        raise ProtocolError("bad_columns")
    if arrays["used_step"].ndim != 2 or arrays["used_step"].shape[1] != n_users:
        raise ProtocolError("bad_used_step")
    return Rows(i, start, arrays)


# The statistics of a trace (peer.process.main packs them) and their types; exactly these.
TRACE_STATS: dict[str, tuple[type, ...]] = {
    "index": (int,),
    "pid": (int,),
    "clock": (str,),
    "config_digest": (str,),
    "steps": (int,),
    "rows_sent": (int,),  # rows 0 … rows_sent-1 went to the spool file or rows/<i>
    "n_steps": (int,),
    "deadline_misses": (int,),
    "messages_sent": (int,),
    "messages_received": (int,),
    "batches_sent": (int,),  # lockstep with d >= 2: puts that carried several states (network.wire.codec.encode_batch)
    "sched": (str,),
    "wall_s": (int, float),
    "cpu_s": (int, float),  # the process's CPU time during the loop [s]
    "interrupted": (bool,),
    "orphaned": (bool,),
    "orchestrator_absent_s": (int, float),  # total time the orchestrator's token was away [s]
    "error": (str, type(None)),
    "gone": (list,),
    "dropped": (dict,),  # peer -> first update without it
    "ctl_rejected": (int,),
    "spool_error": (str, type(None)),
    "peak_rss_kb": (int,),  # the peer process's peak resident memory [kB]
    "blocked_s": (list,),  # lockstep: per user j, seconds spent blocked waiting for j's state
}
_TRACE = frozenset({"stats", "links", "rejected", "arrays"})


def trace_message(stats: Mapping[str, Any], links: list, rejected: Mapping[str, int], arrays) -> bytes:
    """A peer's result: stats (:data:`TRACE_STATS`), per-link statistics, rejected payloads by
    reason; ``arrays`` is empty (the rows reach the orchestrator by the spool file or rows/<i>)."""
    if set(stats) != set(TRACE_STATS):
        raise ValueError(f"trace stats must be exactly {sorted(TRACE_STATS)}, got {sorted(stats)}")
    return msgpack.packb(
        {"stats": dict(stats), "links": links, "rejected": dict(rejected), "arrays": pack_arrays(arrays)},
        default=_plain,
    )


class TraceReply(NamedTuple):
    stats: dict
    links: list
    rejected: dict
    arrays: dict[str, np.ndarray]


def parse_trace(payload: bytes, index: int, n_users: int) -> TraceReply:
    """The trace of peer ``index``: exactly the trace fields, the stats of :data:`TRACE_STATS`
    with their types and this index, rejected counts by reason, and no arrays (the rows come
    by the spool file or rows/<i>)."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except Exception:  # noqa: BLE001
        raise ProtocolError("undecodable") from None
    if not isinstance(body, dict):
        raise ProtocolError("not_a_trace")
    _exact(body, _TRACE)
    stats, links, rejected = body["stats"], body["links"], body["rejected"]
    if not isinstance(stats, dict) or not isinstance(links, list) or not isinstance(rejected, dict):
        raise ProtocolError("not_a_trace")
    _exact(stats, frozenset(TRACE_STATS))
    for name, types in TRACE_STATS.items():
        if type(stats[name]) not in types:
            raise ProtocolError("bad_field", f"{name}={stats[name]!r}"[:80])
    if stats["index"] != index:
        raise ProtocolError("index_not_key", f"{stats['index']} for {index}")
    if not all(type(k) is str and type(v) is int for k, v in rejected.items()):
        raise ProtocolError("bad_rejected")
    if body["arrays"] != {}:
        raise ProtocolError("unexpected_arrays")
    if stats["steps"] > stats["n_steps"] or stats["rows_sent"] > stats["n_steps"] + 1:
        raise ProtocolError("bad_field", f"steps {stats['steps']}, rows {stats['rows_sent']} of {stats['n_steps']}")
    for j, first in stats["dropped"].items():
        if not (type(j) is str and j.isdigit() and int(j) < n_users and type(first) is int):
            raise ProtocolError("bad_field", f"dropped {j!r}: {first!r}"[:80])
    return TraceReply(stats, links, rejected, {})


def drops_of(stats: Iterable[Mapping[str, Any]]) -> dict[tuple[int, int], int]:
    """The unplanned leaves in the peers' result ``stats`` (their ``index`` and ``dropped``):
    {(survivor, dead peer): the first update the survivor ran without it}; malformed entries
    are ignored."""
    out = {}
    for st in stats:
        for j, f in (st.get("dropped") or {}).items():
            if str(j).isdigit() and type(f) is int and type(st.get("index")) is int:
                out[(st["index"], int(j))] = f
    return out


def _plain(obj):
    """msgpack ``default=``: numpy scalars and arrays as plain values."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not serialisable: {type(obj).__name__}")


__all__ = [
    "ORCHESTRATOR",
    "PHASES",
    "STREAM_COLUMNS",
    "UNITS",
    "STREAM_FIELDS",
    "WAKE",
    "Gone",
    "Join",
    "PeerExit",
    "ProtocolError",
    "Rows",
    "TraceReply",
    "STATUS_OPTIONAL",
    "TRACE_STATS",
    "config_digest",
    "config_message",
    "drops_of",
    "exit_message",
    "gone_message",
    "join_message",
    "join_reply",
    "key_leaf",
    "pack_arrays",
    "parse_config",
    "parse_empty",
    "parse_gone",
    "parse_join",
    "parse_join_reply",
    "parse_rows",
    "parse_spool",
    "parse_start",
    "parse_status",
    "parse_trace",
    "rows_message",
    "start_message",
    "status_message",
    "stop_message",
    "trace_message",
    "unpack_arrays",
]
