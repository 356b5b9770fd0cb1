"""A peer's Zenoh side: its session, what Zenoh's callback threads hear, and what it publishes.

Zenoh calls the callbacks on its own threads while the loop thread steps the site; the
state they share is :class:`Signals`, whose every mutation and every read of a collection
happens under one lock (a set iterated in one thread while another adds to it raises).
Scalar flags (``stop_requested`` …) are single assignments read by the loop as a whole.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from typing import Any, Callable

import zenoh

from network.transport import (
    control_publisher,
    local_publisher,
    open_session,
    query_one,
    state_publisher,
)
from network.wire import control as proto
from network.wire import keys
from network.wire.timebase import now_ns

STATE_FIFO_SIZE = 1 << 16


class Signals:
    """What the callbacks tell the loop thread: start, stop, exit, who is present, who is gone."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.started = threading.Event()  # set on ctl/start, and on stop/exit/orphaned (ends the join wait)
        self.wake = threading.Event()  # anything happened (the linger loop waits on it)
        self.start_ns: int | None = None
        self.stop_requested = False
        self.exit_requested = False
        self.orchestrator_gone = False
        self._present: set[str] = set()
        self._gone: list[int] = []
        self._rejected: Counter[str] = Counter()

    def present(self) -> set[str]:
        with self._lock:
            return set(self._present)

    def gone(self) -> list[int]:
        with self._lock:
            return sorted(self._gone)

    def rejected(self) -> dict[str, int]:
        with self._lock:
            return dict(self._rejected)

    def reject(self, reason: str) -> None:
        with self._lock:
            self._rejected[reason] += 1

    def set_present(self, who: str, here: bool) -> None:
        with self._lock:
            (self._present.add if here else self._present.discard)(who)

    def add_gone(self, peer: int) -> bool:
        """Record that ``peer`` died; False if it was known already."""
        with self._lock:
            if peer in self._gone:
                return False
            self._gone.append(peer)
            return True

    def request_stop(self, exit_too: bool = False) -> None:
        self.stop_requested = True
        if exit_too:
            self.exit_requested = True
        self.started.set()
        self.wake.set()


class PeerLink:
    """One peer's Zenoh session in run ``run_id``: subscriptions, publishers, the trace queryable.

    ``on_gone(j)`` is called (on a callback thread) when peer j is declared dead, by
    ``ctl/gone`` or when its liveliness token goes during the run.
    """

    def __init__(self, *, run_id: str, index: int, zenoh_cfg: dict, listen: list[str], connect: list[str]):
        self.run_id = run_id
        self.index = index
        self.connect = connect
        self.signals = Signals()
        self.n_users = 0  # known once the config is: messages naming a peer are checked against it
        self.running = False  # the loop runs: a peer whose token goes is dead, not late
        self.on_gone: Callable[[int], object] = lambda j: None
        self.result: bytes | None = None
        self.phase = "joining"
        try:
            self.session = open_session(zenoh_cfg, listen=listen, connect=connect)
        except Exception as exc:  # noqa: BLE001 — zenoh raises its own ZError
            raise RuntimeError(
                f"cannot open the Zenoh session (listen {listen}, connect {connect}): {exc} (is the port taken?)"
            ) from None
        s = self.session
        self._alive_sub = s.liveliness().declare_subscriber(keys.alive(run_id), self._on_alive, history=True)
        self._ctl_sub = s.declare_subscriber(keys.control(run_id), self._on_control)
        # The loop thread drains this Rust-side FIFO itself, so no Python callback thread takes
        # the GIL during the run, and lockstep blocks in recv() without a thread hand-off. The
        # state publisher sends to remote sessions only; the local WAKE poke unblocks recv().
        self.state_sub = s.declare_subscriber(keys.svo_state(run_id), zenoh.handlers.FifoChannel(STATE_FIFO_SIZE))
        self.try_recv = self.state_sub.handler.try_recv
        self.recv = self.state_sub.handler.recv
        self.state_pub = state_publisher(s, keys.svo_state(run_id, index))
        self._wake_pub = local_publisher(s, keys.svo_state(run_id, f"wake{index}"))
        self._status_pub = control_publisher(s, keys.status(run_id, index))
        self.rows_pub = control_publisher(s, keys.rows(run_id, index))
        self._trace_q = s.declare_queryable(keys.trace(run_id, index), self._on_trace_query)
        self._token: Any = None

    def announce(self) -> None:
        """Declare the liveliness token ``alive/<index>``: every subscription is in place."""
        self._token = self.session.liveliness().declare_token(keys.alive(self.run_id, self.index))

    # ------------------------------------------------------------ callbacks (Zenoh's threads)

    def _on_control(self, sample) -> None:
        what = proto.key_leaf(sample.key_expr)
        payload = sample.payload.to_bytes()
        sig = self.signals
        try:
            if what == "start":
                start_ns = proto.parse_start(payload, now_ns())
                if sig.start_ns is None:
                    sig.start_ns = start_ns
                    sig.started.set()
            elif what == "gone":
                if not self.n_users:
                    raise proto.ProtocolError("gone_before_config")
                self.declare_gone(proto.parse_gone(payload, self.n_users, self.index).peer)
            elif what in ("stop", "exit"):
                proto.parse_empty(payload)
                sig.request_stop(exit_too=what == "exit")
                self.poke()
            else:
                raise proto.ProtocolError("unknown_control", what[:40])
        except proto.ProtocolError as exc:
            sig.reject(f"ctl_{exc.reason}")
        sig.wake.set()

    def _on_alive(self, sample) -> None:
        who = proto.key_leaf(sample.key_expr)
        sig = self.signals
        if sample.kind == zenoh.SampleKind.PUT:
            sig.set_present(who, True)
        else:
            sig.set_present(who, False)
            if who == proto.ORCHESTRATOR:
                sig.orchestrator_gone = True
                sig.request_stop()
                self.poke()
            elif who.isdigit() and self.running and int(who) < self.n_users:
                self.declare_gone(int(who))  # its session ended mid-run: it is dead
        sig.wake.set()

    def _on_trace_query(self, query) -> None:
        if self.result is not None:
            query.reply(keys.trace(self.run_id, self.index), self.result)
        else:
            query.reply_err(f'{{"phase": "{self.phase}"}}'.encode())

    def declare_gone(self, peer: int) -> None:
        if peer != self.index and self.signals.add_gone(peer):
            self.on_gone(peer)
            self.poke()

    # ------------------------------------------------------------ the loop thread's side

    def poke(self) -> None:
        """Wake the loop thread if it is blocked in the state FIFO's recv() (lockstep)."""
        try:
            self._wake_pub.put(proto.WAKE)
        except Exception:  # noqa: BLE001 — the session may be closing
            pass

    def stop_listening(self) -> None:
        """No more neighbour states (this site has left): undeclare the state subscriber, so no
        queue fills up on this side while the others run on (the state publisher blocks)."""
        try:
            self.state_sub.undeclare()
        except Exception:  # noqa: BLE001 — the session may be closing
            pass

    def peers_seen(self) -> list[int]:
        return sorted(int(p) for p in self.signals.present() if p.isdigit() and int(p) != self.index)

    def status(self, **body: Any) -> None:
        self._status_pub.put(proto.status_message(index=self.index, phase=self.phase, pid=os.getpid(), **body))

    def fetch_config(self, timeout_s: float) -> dict:
        """The resolved config from the orchestrator's ``config`` queryable; RuntimeError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.signals.stop_requested:
            raw = query_one(self.session, keys.config(self.run_id), timeout_s=1.0)
            if raw is not None:
                return proto.parse_config(raw)
            time.sleep(0.1)
        raise RuntimeError(
            f"cannot reach the orchestrator: no config at {keys.config(self.run_id)} "
            f"within {timeout_s:g} s via {self.connect} (is --connect right?)"
        )

    def close(self) -> None:
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 — closing a session that is already gone
            pass
