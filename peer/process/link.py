"""A peer's Zenoh side: its session, what Zenoh's callback threads hear, and what it publishes.

Zenoh calls the callbacks on its own threads while the loop thread steps the site; the
state they share is :class:`Signals`, whose every mutation and every read of a collection
or of a pair of values happens under one lock (a set iterated in one thread while another
adds to it raises). Scalar flags (``stop_requested`` …) are single assignments read by the
loop as a whole. What else both sides touch, and why it is safe:

* ``PeerLink.result`` (bytes) and ``phase`` (str): written by the loop thread, read by the
  trace queryable's callback; one reference assignment each (atomic under the GIL), and the
  result is written before the phase says ``done``.
* ``PeerLink.n_users`` and ``running``: written once by the loop thread before the state
  they guard exists (the inbox, the loop); a callback reading the old value treats the
  message as early and counts or ignores it.
* ``PeerLink.on_gone``: set by the loop thread right after the site exists, *before* it
  replays :meth:`Signals.gone` into the inbox, so a peer declared dead in between is marked
  either by the replay or by the callback (marking a peer gone twice changes nothing).
* the :class:`network.shim.inbox.Inbox` has its own lock; the state FIFO is Zenoh's.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections import Counter
from typing import Any, Callable

import zenoh

from haptic_coop.network.auth import CredentialsError
from haptic_coop.network.identity import check_holder
from haptic_coop.network.transport import (
    control_publisher,
    local_publisher,
    open_session,
    query_one,
    state_publisher,
)
from haptic_coop.network.wire import control as proto
from haptic_coop.network.wire import keys
from haptic_coop.network.wire.timebase import now_ns

STATE_FIFO_SIZE = 1 << 16
TICK_S = 0.1  # the loop thread is woken at least this often while it blocks (lockstep): status, checks


class Signals:
    """What the callbacks tell the loop thread: start, stop, exit, who is present, who is gone."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.started = threading.Event()  # set on ctl/start, and on stop/exit/orphaned (ends the join wait)
        self.wake = threading.Event()  # anything happened (the join and linger loops wait on it)
        self.start_ns: int | None = None
        self.stop_requested = False
        self.exit_requested = False
        self._orchestrator_seen = False
        self._orchestrator_lost_at: float | None = None  # monotonic [s]: its token went (None: here)
        self._orchestrator_absent_s = 0.0  # total of the absences that ended [s]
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

    def orchestrator_here(self, here: bool) -> None:
        """The orchestrator's token came (``here``) or went."""
        with self._lock:
            now = time.monotonic()
            if here:
                self._orchestrator_seen = True
                if self._orchestrator_lost_at is not None:
                    self._orchestrator_absent_s += now - self._orchestrator_lost_at
                    self._orchestrator_lost_at = None
            elif self._orchestrator_lost_at is None:
                self._orchestrator_lost_at = now

    def orchestrator_seen(self) -> bool:
        """The orchestrator's token was seen at least once (its session is reachable)."""
        with self._lock:
            return self._orchestrator_seen

    def orchestrator_absent(self) -> tuple[float, float]:
        """(how long the orchestrator has been away now, 0 if here; total time away) [s]."""
        with self._lock:
            now = time.monotonic()
            current = 0.0 if self._orchestrator_lost_at is None else now - self._orchestrator_lost_at
            return current, self._orchestrator_absent_s + current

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

    def __init__(
        self,
        *,
        run_id: str,
        index: int,
        zenoh_cfg: dict,
        listen: list[str],
        connect: list[str],
        credentials_file: str | None = None,
    ):
        self.run_id = run_id
        self.index = index
        self.connect = connect
        self.credentials_file = credentials_file
        self.signals = Signals()
        self.digest = ""  # the config digest (network.wire.control.config_digest), once the config is known
        self.n_users = 0  # known once the config is: messages naming a peer are checked against it
        self.running = False  # the loop runs: a peer whose token goes is dead, not late
        self.on_gone: Callable[[int], object] = lambda j: None
        self.result: bytes | None = None
        self.phase = "joining"
        try:
            if credentials_file is not None:
                check_holder(credentials_file, index)
            self.session = open_session(zenoh_cfg, listen=listen, connect=connect, credentials_file=credentials_file)
        except CredentialsError as exc:
            raise CredentialsError(f"--credentials {exc}") from None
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
        self._ticking = threading.Event()
        self._ticker: threading.Thread | None = None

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
            if who == proto.ORCHESTRATOR:
                sig.orchestrator_here(True)
        else:
            sig.set_present(who, False)
            if who == proto.ORCHESTRATOR:
                # Not a stop: the orchestrator may be paused or cut off for a while. The run
                # goes on, the result is kept, and PeerProcess.orphaned() gives up only
                # after ORCHESTRATOR_WAIT_S without it.
                sig.orchestrator_here(False)
                self.poke()
            elif who.isdigit() and self.running and int(who) < self.n_users:
                self.declare_gone(int(who))  # its session ended mid-run: it is dead
            self.stop_if_cut_off()
        sig.wake.set()

    def stop_if_cut_off(self) -> None:
        """The orchestrator *and* every other peer gone at once: this peer is the one cut off
        (a host off the network), not the orchestrator paused (the peers still hear each other
        then). Stepping on alone would record a run nobody else took part in: stop, keep the
        result, and wait for the orchestrator as after any run."""
        sig = self.signals
        if self.running and self.n_users > 1 and sig.orchestrator_absent()[0] > 0.0:
            if set(sig.gone()) >= set(range(self.n_users)) - {self.index}:
                sig.request_stop()
                self.poke()

    def _on_trace_query(self, query) -> None:
        if self.result is not None:
            query.reply(keys.trace(self.run_id, self.index), self.result)
        else:
            query.reply_err(f'{{"phase": "{self.phase}"}}'.encode())

    def declare_gone(self, peer: int) -> None:
        if peer != self.index and self.signals.add_gone(peer):
            self.on_gone(peer)
            self.poke()
            self.stop_if_cut_off()

    # ------------------------------------------------------------ the loop thread's side

    def poke(self) -> None:
        """Wake the loop thread if it is blocked in the state FIFO's recv() (lockstep)."""
        try:
            self._wake_pub.put(proto.WAKE)
        except Exception:  # noqa: BLE001 — the session may be closing
            pass

    def listen_to(self, sender: int) -> None:
        """Take the states of one sender only (a scheme's star: a user hears the server alone), so the
        others' states do not travel here at all: the state subscriber and the wake poke move under
        that sender's key (``svo/<sender>/**`` holds the key itself). Before the run starts."""
        key = keys.svo_state(self.run_id, sender)
        old_sub, old_wake = self.state_sub, self._wake_pub
        self.state_sub = self.session.declare_subscriber(f"{key}/**", zenoh.handlers.FifoChannel(STATE_FIFO_SIZE))
        self.try_recv = self.state_sub.handler.try_recv
        self.recv = self.state_sub.handler.recv
        self._wake_pub = local_publisher(self.session, f"{key}/wake{self.index}")
        old_sub.undeclare()
        old_wake.undeclare()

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
        self._status_pub.put(
            proto.status_message(index=self.index, phase=self.phase, pid=os.getpid(), digest=self.digest, **body)
        )

    def unreachable(self, connect_timeout_s: float) -> RuntimeError:
        hint = "" if self.credentials_file else "; a run's processes need its credentials: --credentials FILE"
        return RuntimeError(
            f"cannot reach the orchestrator: no session with it within {connect_timeout_s:g} s via "
            f"{self.connect} (is --connect right? is --credentials this run's file?{hint})"
        )

    def wait_for_orchestrator(self, connect_timeout_s: float) -> None:
        """Return once the orchestrator's token is seen (its session is reachable and let us in);
        RuntimeError if it is not within ``connect_timeout_s``."""
        deadline = time.monotonic() + connect_timeout_s
        while not self.signals.orchestrator_seen():
            if time.monotonic() > deadline or self.signals.stop_requested:
                raise self.unreachable(connect_timeout_s)
            self.signals.wake.wait(0.05)
            self.signals.wake.clear()

    def fetch_config(self, connect_timeout_s: float, timeout_s: float) -> dict:
        """The resolved config from the orchestrator's ``config`` queryable.

        Waits up to ``connect_timeout_s`` for the orchestrator's session, then up to
        ``timeout_s`` in all for its answer (a machine busy starting 64 peers answers
        late, an unreachable endpoint never: only the first wait is short). RuntimeError."""
        deadline = time.monotonic() + timeout_s
        self.wait_for_orchestrator(connect_timeout_s)
        while time.monotonic() < deadline and not self.signals.stop_requested:
            raw = query_one(self.session, keys.config(self.run_id), timeout_s=1.0)
            if raw is not None:
                return proto.parse_config(raw)
            time.sleep(0.1)
        raise RuntimeError(
            f"the orchestrator did not answer at {keys.config(self.run_id)} within {timeout_s:g} s via {self.connect}"
        )

    def join(self, digest: str, timeout_s: float) -> tuple[bool, str | None]:
        """Ask the orchestrator for this index (``join/<i>``): (accepted, why not).
        RuntimeError if nobody answers within ``timeout_s``."""
        self.digest = digest
        zid = str(self.session.info.zid())
        body = proto.join_message(self.index, digest, os.getpid(), zid, socket.gethostname())
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.signals.stop_requested:
            for reply in self.session.get(keys.join(self.run_id, self.index), payload=body, timeout=1.0):
                if reply.ok is not None:
                    try:
                        return proto.parse_join_reply(reply.ok.payload.to_bytes())
                    except proto.ProtocolError:
                        self.signals.reject("join_reply_malformed")
            time.sleep(0.1)
        raise RuntimeError(
            f"no orchestrator answered the join at {keys.join(self.run_id, self.index)} within "
            f"{timeout_s:g} s via {self.connect}"
        )

    def start_ticker(self) -> None:
        """Poke the loop thread every TICK_S until :meth:`stop_ticker` (lockstep: a loop blocked
        on a neighbour's state still sends its status and checks for stop and orphaning)."""

        def tick() -> None:
            while not self._ticking.wait(TICK_S):
                self.poke()

        self._ticking.clear()
        self._ticker = threading.Thread(target=tick, name="tick", daemon=True)
        self._ticker.start()

    def stop_ticker(self) -> None:
        self._ticking.set()
        if self._ticker is not None:
            self._ticker.join(1.0)

    def close(self) -> None:
        self.stop_ticker()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 — closing a session that is already gone
            pass
