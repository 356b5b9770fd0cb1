"""The orchestrator's control plane: its Zenoh session in a run, and everything it hears and says.

It serves the resolved config, watches the peers' liveliness tokens and status messages,
keeps the rows they stream, starts, stops and releases them, announces dead peers, and
fetches every peer's trace over its queryable (so peers on other hosts work alike). The
messages are network.wire.control's; garbage is counted by reason, never kept.

It admits the peers on ``join/<i>`` (one session per index, the run's config digest, and
only the launched process for a launched index), records who it refused, takes statuses
only with the run's digest from a joined index, and takes a trace only from the session
that joined as that peer (Zenoh's replier id); anything else is counted by reason.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import zenoh

from haptic_coop.network.transport import control_publisher, open_session
from haptic_coop.network.wire import control as proto
from haptic_coop.network.wire import keys
from haptic_coop.network.wire.timebase import now_ns
from haptic_coop.orchestrator.engine.collect import PeerResult

START_LEAD_S = 0.3  # the common start is this far ahead of ctl/start, so every peer hears it in time
# How long a fetched trace waits for the rows it says were sent: a peer back in touch with an
# orchestrator that was away publishes the rows it held then, and they may come after its trace.
ROWS_WAIT_S = 5.0


class ControlPlane:
    """One Zenoh session for the orchestrator of run ``run_id`` (config: the resolved config dict);
    in the client topology it is the run's Zenoh router (network.wire.topology)."""

    def __init__(
        self,
        run_id: str,
        cfg: dict,
        listen: list[str],
        credentials_file: str | None = None,
        launched: Iterable[int] = (),
    ):
        self.run_id = run_id
        self.cfg = cfg
        self.n = len(cfg["users"])
        self.listen = listen
        self.credentials_file = credentials_file
        self.digest = proto.config_digest(cfg)
        self.status: dict[int, dict] = {}
        self.status_at: dict[int, float] = {}  # monotonic time of each peer's newest status [s]
        self.present: set[int] = set()
        self.ever_present: set[int] = set()
        self.changed = threading.Condition()
        self.rejected: Counter[str] = Counter()  # garbage on status/, rows/, join/, trace/, spools, by reason
        self.joined: dict[int, proto.Join] = {}  # the admitted claimant of each index
        self.refused: list[dict] = []  # every claimant refused, and why
        self.intruders: list[dict] = []  # trace answers from a session that is not the peer's
        self._launched = set(launched)  # indices launched here: only the process we started may join
        self._pids: dict[int, int] = {}  # their pids, once started (local and netns)
        self._rows: dict[int, dict[int, dict[str, np.ndarray]]] = {i: {} for i in range(self.n)}
        self._config_bytes = proto.config_message(cfg)
        self.spools: dict[int, Path] = {}  # peer -> the file it appends its rows to (peers on this machine)
        self.session = open_session(
            cfg.get("zenoh"), listen=listen, role="orchestrator", credentials_file=credentials_file
        )
        s = self.session
        self._config_q = s.declare_queryable(keys.config(run_id), self._on_config_query)
        self._join_q = s.declare_queryable(keys.join(run_id), self._on_join)
        self._status_sub = s.declare_subscriber(keys.status(run_id), self._on_status)
        self._alive_sub = s.liveliness().declare_subscriber(keys.alive(run_id), self._on_alive, history=True)
        self._rows_sub = s.declare_subscriber(keys.rows(run_id), self._on_rows)
        self._ctl = {
            what: control_publisher(s, keys.control(run_id, what)) for what in ("start", "stop", "exit", "gone")
        }
        self._token = s.liveliness().declare_token(keys.alive(run_id, proto.ORCHESTRATOR))

    # ------------------------------------------------------------ callbacks (Zenoh's threads)

    def _on_config_query(self, query) -> None:
        query.reply(keys.config(self.run_id), self._config_bytes)

    def _reject(self, reason: str) -> None:
        with self.changed:
            self.rejected[reason] += 1

    def expect(self, index: int, pid: int) -> None:
        """Launched peer ``index`` is process ``pid`` of this machine: only it may join as ``index``."""
        with self.changed:
            self._pids[index] = pid

    def _admit(self, j: proto.Join) -> str | None:
        """Why claimant ``j`` may not take its index (None: it may; "": not yet). Under the lock."""
        if j.digest != self.digest:
            return f"its config digest {j.digest[:12]}… differs from the run's {self.digest[:12]}… (another config)"
        first = self.joined.get(j.peer)
        if first is not None and first.zid != j.zid:
            return f"index {j.peer} is taken by pid {first.pid} on {first.host} (session {first.zid[:8]}…)"
        if j.peer in self._launched:
            pid = self._pids.get(j.peer)
            if pid is None:
                return ""  # not started yet: no answer, the launched peer asks again
            if pid != j.pid or j.host != socket.gethostname():
                return f"index {j.peer} is launched by this orchestrator (pid {pid} on {socket.gethostname()})"
        return None

    def _on_join(self, query) -> None:
        try:
            j = proto.parse_join(query.key_expr, query.payload.to_bytes() if query.payload else b"", self.n)
        except proto.ProtocolError as exc:
            return self._reject(f"join_{exc.reason}")
        with self.changed:
            reason = self._admit(j)
            if reason == "":
                return
            if reason is None:
                self.joined[j.peer] = j
            else:
                self.refused.append(
                    {"index": j.peer, "pid": j.pid, "host": j.host, "zid": j.zid, "digest": j.digest, "reason": reason}
                )
            self.changed.notify_all()
        query.reply(keys.join(self.run_id, j.peer), proto.join_reply(reason is None, reason))

    def _on_status(self, sample) -> None:
        try:
            body = proto.parse_status(sample.key_expr, sample.payload.to_bytes(), self.n, self.digest)
        except proto.ProtocolError as exc:
            return self._reject(f"status_{exc.reason}")
        with self.changed:
            if body["index"] not in self.joined:
                self.rejected["status_not_joined"] += 1
                return
            self.status[body["index"]] = body
            self.status_at[body["index"]] = time.monotonic()
            self.changed.notify_all()

    def _on_alive(self, sample) -> None:
        who = proto.key_leaf(sample.key_expr)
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
        try:
            rows = proto.parse_rows(sample.key_expr, sample.payload.to_bytes(), self.n)
        except proto.ProtocolError as exc:
            return self._reject(f"rows_{exc.reason}")
        with self.changed:
            self._rows[rows.peer][rows.start] = rows.arrays

    # ------------------------------------------------------------ what was heard

    def statuses(self) -> dict[int, dict]:
        with self.changed:
            return dict(self.status)

    def status_times(self) -> dict[int, float]:
        """{index: monotonic time [s] of its newest status}."""
        with self.changed:
            return dict(self.status_at)

    def seen_ever(self) -> set[int]:
        with self.changed:
            return set(self.ever_present)

    def rejected_counts(self) -> dict[str, int]:
        with self.changed:
            return dict(self.rejected)

    def admissions(self) -> tuple[dict[int, proto.Join], list[dict], list[dict]]:
        """(joined, refused, intruders), copies."""
        with self.changed:
            return dict(self.joined), [dict(r) for r in self.refused], [dict(r) for r in self.intruders]

    def rows(self, index: int) -> dict[str, np.ndarray] | None:
        """Every row of peer ``index`` the orchestrator has, contiguous from row 0: its spool file (a
        peer on this machine) merged with what it published on rows/<i> (a peer elsewhere, or one whose
        spool failed). None if there is no row 0."""
        with self.changed:
            chunks = dict(self._rows.get(index, {}))
        path = self.spools.get(index)
        if path is not None:
            try:
                data = Path(path).read_bytes()
            except OSError:
                data = b""
            try:
                for r in proto.parse_spool(data, self.n, index):
                    chunks.setdefault(r.start, r.arrays)
            except proto.ProtocolError as exc:
                self._reject(f"spool_{exc.reason}")
        parts, at = [], 0
        while at in chunks:
            parts.append(chunks[at])
            at += len(chunks[at]["x_copy"])
        if not parts:
            return None
        return {name: np.concatenate([p[name] for p in parts]) for name in proto.STREAM_FIELDS}

    def rows_sent_by(self, index: int, rows_sent: int, wait_s: float = ROWS_WAIT_S) -> dict[str, np.ndarray] | None:
        """:meth:`rows`, once the ``rows_sent`` rows the peer's trace says it sent are here, or after
        ``wait_s``: a peer whose orchestrator was away publishes the rows it held when it is back,
        and they may come after its trace."""
        deadline = time.monotonic() + wait_s
        while True:
            arrays = self.rows(index)
            have = 0 if arrays is None else len(arrays["x_copy"])
            if have >= rows_sent or time.monotonic() >= deadline:
                return arrays
            time.sleep(0.05)

    def rows_result(self, index: int, stats: dict) -> PeerResult | None:
        """A PeerResult from the rows alone (a peer that died, or did not answer: its trace up to its last flush)."""
        arrays = self.rows(index)
        if arrays is None:
            return None
        last = self.statuses().get(index, {})
        st = {
            "index": index,
            "steps": len(arrays["x_copy"]) - 1,
            "n_steps": last.get("n_steps"),
            "deadline_misses": last.get("misses"),
            "messages_sent": last.get("sent"),
            "messages_received": last.get("received"),
            "pid": last.get("pid"),
            "from_rows_only": True,
            **stats,
        }
        return PeerResult(index, st, [], {}, arrays)

    def ready(self) -> set[int]:
        with self.changed:
            return {
                i
                for i, s in self.status.items()
                if s.get("phase") == "ready" and i in self.present and i in self.joined
            }

    def wait_ready(self, timeout_s: float, abort: Callable[[], str | None] = lambda: None) -> list[int]:
        """Block until every peer reports ``ready``; returns the peers still not ready (empty: all).

        ``abort()`` is polled; if it returns a message, raise RuntimeError with it (a launched
        peer that exited, say)."""
        deadline = time.monotonic() + timeout_s
        while len(self.ready()) < self.n:
            msg = abort()
            if msg:
                raise RuntimeError(msg)
            left = deadline - time.monotonic()
            if left <= 0:
                break
            with self.changed:
                self.changed.wait(min(left, 0.1))
        return sorted(set(range(self.n)) - self.ready())

    # ------------------------------------------------------------ what it says

    def start(self, lead_s: float = START_LEAD_S) -> int:
        """Tell every peer to start at now + lead_s (peer clock, ns); returns that time."""
        start_ns = now_ns() + int(lead_s * 1e9)
        self._ctl["start"].put(proto.start_message(start_ns))
        return start_ns

    def stop(self) -> None:
        self._ctl["stop"].put(proto.stop_message())

    def exit(self) -> None:
        self._ctl["exit"].put(proto.exit_message())

    def gone(self, index: int, last_step: int) -> None:
        """Tell the other peers that ``index`` died after ``last_step``: each drops it from an update of its
        own (lockstep: the first needing a state it never sent; realtime: the next) and reports it."""
        self._ctl["gone"].put(proto.gone_message(index, last_step))

    def _from_the_peer(self, index: int, reply) -> bool:
        """Whether a reply on trace/<index> comes from the session that joined as ``index``
        (Zenoh's replier id); anything else is recorded as an intruder and rejected."""
        rid = getattr(reply, "replier_id", None)
        zid = str(rid.zid) if rid is not None else None
        with self.changed:
            joined = self.joined.get(index)
            if joined is None or zid is None or zid == joined.zid:
                return True
            self.rejected["trace_wrong_replier"] += 1
            if not any(x["zid"] == zid and x["index"] == index for x in self.intruders):
                self.intruders.append({"index": index, "zid": zid, "expected_zid": joined.zid})
        return False

    def fetch(self, index: int, timeout_s: float = 10.0, deadline: float | None = None) -> PeerResult | None:
        """The trace of one peer, once it has finished (retries while it reports still running).

        Every queryable on trace/<index> is asked (target ALL, no consolidation), every answer
        is looked at (so an intruder is seen even when the peer answers first), and only the
        answer of the session that joined as ``index`` is taken."""
        deadline = min(deadline or float("inf"), time.monotonic() + timeout_s)
        while time.monotonic() < deadline:
            left = max(0.05, deadline - time.monotonic())
            replies = self.session.get(
                keys.trace(self.run_id, index),
                timeout=min(left, 5.0),
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            trace = None
            for reply in replies:
                if reply.ok is None or not self._from_the_peer(index, reply) or trace is not None:
                    continue
                try:
                    trace = proto.parse_trace(reply.ok.payload.to_bytes(), index, self.n)
                except proto.ProtocolError as exc:
                    self._reject(f"trace_{exc.reason}")
            if trace is not None:
                arrays = self.rows_sent_by(index, trace.stats["rows_sent"])
                if arrays is None:
                    return None
                return PeerResult(index, trace.stats, trace.links, trace.rejected, arrays)
            time.sleep(0.05)
        return None

    def fetch_all(
        self, timeout_s: float = 10.0, skip: set[int] | frozenset[int] = frozenset(), deadline: float | None = None
    ) -> list[PeerResult | None]:
        return [None if i in skip else self.fetch(i, timeout_s, deadline) for i in range(self.n)]

    def close(self) -> None:
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 — closing a session that is already gone
            pass
