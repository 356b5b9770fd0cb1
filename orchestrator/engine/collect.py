"""The orchestrator's side of the Zenoh protocol (see peer/process/main.py): serve the config, watch
the peers join, start and stop them, and fetch every peer's trace over a queryable (so it
works when peers run on other hosts), then assemble the N peers' columns into one Trace.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import zenoh

from network.transport import control_publisher, open_session
from network.wire import keys
from orchestrator.analysis.reference import Trace
from peer.process.main import ORCHESTRATOR, STREAM_FIELDS, unpack_arrays

PHASES = ("joining", "ready", "running", "done", "stopped", "failed")


@dataclass
class PeerResult:
    index: int
    stats: dict[str, Any]
    links: list[dict]
    rejected: dict
    arrays: dict[str, np.ndarray]


class RunLink:
    """One Zenoh session for the orchestrator of run ``run_id``."""

    def __init__(self, run_id: str, cfg: dict, listen: list[str]):
        self.run_id = run_id
        self.cfg = cfg
        self.n = len(cfg["users"])
        self.listen = listen
        self.status: dict[int, dict] = {}
        self.present: set[int] = set()
        self.ever_present: set[int] = set()
        self.changed = threading.Condition()
        self.rejected: dict[str, int] = {}  # garbage on status/ and rows/, by reason
        self._rows: dict[int, dict[int, dict[str, np.ndarray]]] = {i: {} for i in range(self.n)}
        self.session = open_session(cfg.get("zenoh"), listen=listen)
        self._config_bytes = json.dumps(cfg).encode()
        self.config_q = self.session.declare_queryable(keys.config(run_id), self._on_config_query)
        self.status_sub = self.session.declare_subscriber(keys.status(run_id), self._on_status)
        self.alive_sub = self.session.liveliness().declare_subscriber(keys.alive(run_id), self._on_alive, history=True)
        self.rows_sub = self.session.declare_subscriber(keys.rows(run_id), self._on_rows)
        self.ctl = {
            what: control_publisher(self.session, keys.control(run_id, what))
            for what in ("start", "stop", "exit", "gone")
        }
        self.token = self.session.liveliness().declare_token(keys.alive(run_id, ORCHESTRATOR))

    # ------------------------------------------------------------ callbacks

    def _on_config_query(self, query) -> None:
        query.reply(keys.config(self.run_id), self._config_bytes)

    def _reject(self, reason: str) -> None:
        with self.changed:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _on_status(self, sample) -> None:
        try:
            body = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            return self._reject("status_undecodable")
        i = body.get("index") if isinstance(body, dict) else None
        key_i = str(sample.key_expr).rsplit("/", 1)[-1]
        if (
            type(i) is not int
            or not 0 <= i < self.n
            or key_i != str(i)
            or body.get("phase") not in PHASES
            or type(body.get("step", 0)) is not int
        ):
            return self._reject("status_invalid")
        with self.changed:
            self.status[i] = body
            self.changed.notify_all()

    def _on_alive(self, sample) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if not who.isdigit():
            return
        with self.changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self.present.add(int(who))
                self.ever_present.add(int(who))
            else:
                self.present.discard(int(who))
            self.changed.notify_all()

    def _on_rows(self, sample) -> None:
        """A chunk of a peer's recorded rows (Peer.stream_rows); invalid ones are counted, never kept."""
        try:
            body = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            i, start = body["index"], body["from"]
            if (
                type(i) is not int
                or not 0 <= i < self.n
                or str(sample.key_expr).rsplit("/", 1)[-1] != str(i)
                or type(start) is not int
                or start < 0
            ):
                raise ValueError("bad header")
            arrays = unpack_arrays(body["arrays"])
            rows = {len(a) for a in arrays.values()}
            if set(arrays) != set(STREAM_FIELDS) or len(rows) != 1:
                raise ValueError("bad arrays")
            if arrays["used_step"].ndim != 2 or arrays["used_step"].shape[1] != self.n:
                raise ValueError("bad used_step")
        except Exception:  # noqa: BLE001 — garbage on rows/*
            return self._reject("rows_invalid")
        with self.changed:
            self._rows[i][start] = arrays

    def streamed(self, index: int) -> dict[str, np.ndarray] | None:
        """The rows of peer ``index`` received so far on rows/<i>, contiguous from row 0 (None if none)."""
        with self.changed:
            chunks = dict(self._rows.get(index, {}))
        parts, at = [], 0
        while at in chunks:
            parts.append(chunks[at])
            at += len(chunks[at]["x_copy"])
        if not parts:
            return None
        return {name: np.concatenate([p[name] for p in parts]) for name in STREAM_FIELDS}

    def streamed_result(self, index: int, stats: dict[str, Any]) -> PeerResult | None:
        """A PeerResult from the streamed rows (a peer that died: its trace up to the last chunk)."""
        arrays = self.streamed(index)
        if arrays is None:
            return None
        steps = len(arrays["x_copy"]) - 1
        arrays["lateness_ns"] = np.zeros(steps + 1, dtype=np.int64)
        last = self.status.get(index, {})
        st = {
            "index": index,
            "steps": steps,
            "n_steps": last.get("n_steps"),
            "deadline_misses": last.get("misses"),
            "messages_sent": last.get("sent"),
            "messages_received": last.get("received"),
            "lateness_us_p50": None,
            "lateness_us_p99": None,
            "lateness_us_max": None,
            "pid": last.get("pid"),
            "from_streamed_rows": True,
            **stats,
        }
        return PeerResult(index, st, [], {}, arrays)

    def gone(self, index: int, last_step: int) -> None:
        """Tell the other peers that ``index`` died after ``last_step``: never wait for it again."""
        self.ctl["gone"].put(json.dumps({"peer": int(index), "last_step": int(last_step)}).encode())

    # ------------------------------------------------------------ lifecycle

    def ready(self) -> set[int]:
        return {i for i, s in self.status.items() if s.get("phase") == "ready" and i in self.present}

    def wait_ready(self, timeout_s: float, abort=lambda: None) -> list[int]:
        """Block until every peer reports ``ready``; returns the peers still not ready (empty: all).

        ``abort()`` is polled; if it returns a message, raise RuntimeError with it (a launched
        peer that exited, say)."""
        deadline = time.monotonic() + timeout_s
        with self.changed:
            while len(self.ready()) < self.n:
                msg = abort()
                if msg:
                    raise RuntimeError(msg)
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.changed.wait(min(left, 0.1))
            return sorted(set(range(self.n)) - self.ready())

    def start(self, lead_s: float = 0.3) -> int:
        """Tell every peer to start at now + lead_s (epoch ns, monotonic-derived); returns it."""
        from peer.process.clock import now_ns

        start_ns = now_ns() + int(lead_s * 1e9)
        self.ctl["start"].put(json.dumps({"start_ns": start_ns}).encode())
        return start_ns

    def stop(self) -> None:
        self.ctl["stop"].put(b"{}")

    def exit(self) -> None:
        self.ctl["exit"].put(b"{}")

    def phases(self) -> dict[int, str]:
        return {i: s.get("phase", "?") for i, s in self.status.items()}

    def fetch(self, index: int, timeout_s: float = 10.0, deadline: float | None = None) -> PeerResult | None:
        """The trace of one peer, once it has finished (retries while it reports still running)."""
        deadline = min(deadline or float("inf"), time.monotonic() + timeout_s)
        while time.monotonic() < deadline:
            left = max(0.5, deadline - time.monotonic())
            left = max(0.05, deadline - time.monotonic())
            for reply in self.session.get(keys.trace(self.run_id, index), timeout=min(left, 5.0)):
                if reply.ok is not None:
                    try:
                        body = msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
                    except Exception:  # noqa: BLE001
                        continue
                    return PeerResult(
                        index,
                        body["stats"],
                        body.get("links", []),
                        body.get("rejected", {}),
                        unpack_arrays(body["arrays"]),
                    )
            time.sleep(0.05)
        return None

    def fetch_all(
        self, timeout_s: float = 10.0, skip: set[int] = frozenset(), deadline: float | None = None
    ) -> list[PeerResult | None]:
        return [None if i in skip else self.fetch(i, timeout_s, deadline) for i in range(self.n)]

    def close(self) -> None:
        try:
            self.session.close()
        except Exception:
            pass


def assemble(cfg: dict, results: list[PeerResult | None], failed: set[int] = frozenset()) -> tuple[Trace, int]:
    """The N peers' recorded columns as one Trace, cut to the steps every peer completed.

    ``failed``: peers that died; the trace then runs to the steps every *survivor* completed
    and a failed peer's columns are NaN (used_step -1) after its last collected row."""
    n = len(cfg["users"])
    have = [r for r in results if r is not None]
    alive = [r for r in have if r.index not in failed]
    if failed:
        steps = min((int(r.stats["steps"]) for r in alive), default=0) if len(alive) == n - len(failed) else 0
    else:
        steps = min((int(r.stats["steps"]) for r in have), default=0) if len(have) == n else 0
    rows = steps + 1
    cols = {
        name: np.full((rows, n), np.nan)
        for name in ("x_device", "v_device", "x_copy", "v_copy", "f_coupling", "f_coordination")
    }
    used = np.full((rows, n, n), -1, dtype=np.int64)
    for r in have:
        a = r.arrays
        m = min(rows, len(a["x_copy"]))
        for name in cols:
            cols[name][:m, r.index] = a[name][:m]
        used[:m, r.index, :] = a["used_step"][:m]
        used[:, r.index, r.index] = -1
    t = np.arange(rows) / float(cfg["rate_hz"])
    return Trace(
        t,
        cols["x_device"],
        cols["v_device"],
        cols["x_copy"],
        cols["v_copy"],
        cols["f_coupling"],
        cols["f_coordination"],
        used,
    ), steps
