"""`peer`: one user site as its own OS process, stepping its SVO copy at 1 kHz over Zenoh.

Normally launched by ``orchestrator run``; a peer on another host is started by hand with
only the run id, its index and an endpoint of the orchestrator (see README, "Running peers
by hand / across hosts")::

    peer --run-id R --index 2 --connect tcp/10.0.0.1:7447 --listen tcp/0.0.0.0:7448

Protocol (keys from network.keys, all under ``haptic/<run>/``):

1. open the session, fetch the resolved config from the orchestrator's queryable
   ``config`` (unless ``--config FILE``, a resolved config as JSON), subscribe to ``svo/*`` and ``ctl/*``, declare the
   ``trace/<i>`` queryable, then the liveliness token ``alive/<i>``.
2. publish ``status/<i>`` (JSON) ~10 Hz: phase ``joining`` until the tokens of every other
   peer are seen, then ``ready``; ``running`` with step, misses, lateness; ``done``.
3. ``ctl/start`` {"start_ns": t} (Unix epoch ns, the common start time) starts the loop;
   ``ctl/stop`` ends it early (the trace so far is kept); ``ctl/exit`` ends the process.
4. at the end the ``trace/<i>`` queryable serves the recorded arrays and statistics
   (msgpack, see :func:`pack_result`), until ``ctl/exit``, the orchestrator's token
   ``alive/orchestrator`` goes away, or ``--linger`` seconds pass.

The peer exits by itself when the orchestrator disappears: its liveliness token goes, or
(when launched locally, ``--parent-pid``) the parent process dies (PR_SET_PDEATHSIG on Linux,
plus a parent-pid check).
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import os
import signal
import sys
import threading
import time
from typing import Any

import msgpack
import numpy as np
import zenoh

from network.shim.inbox import Inbox
from network.shim.inbox import period_ns as _period_ns
from network.transport import (
    control_publisher,
    free_port,
    local_publisher,
    loopback_endpoint,
    open_session,
    query_one,
    state_publisher,
)
from network.wire import keys
from network.wire.codec import encode_state
from peer.model.couplers import neighbour_mean
from peer.model.dynamics import SiteState, step
from peer.model.params import initial_state, site_params, users_of
from peer.model.params import n_steps as config_steps
from peer.process.clock import RealtimeClock, now_ns, tune_for_realtime

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_ORPHANED = 0, 1, 2, 3
ORCHESTRATOR = "orchestrator"
STREAM_FIELDS = (
    "x_device",
    "v_device",
    "x_copy",
    "v_copy",
    "f_coupling",
    "f_coordination",
    "used_step",
    "t_ns",
    "work_ns",
)
WAKE = b"\x00wake"  # local poke on svo/wake<i>: unblocks the loop thread's recv() (never a state)
# Recorded rows are streamed every ROWS_EVERY steps, ROWS_CHUNK rows per message at most
# (~1 kB with 3 users). Small and often, because measured here a put of ~9 kB or more from
# the loop thread stalled every peer's loop for 5-12 ms (20-50 missed deadlines per
# peer per run at 100-step chunks), while 10-row chunks cost nothing measurable.
ROWS_EVERY = 10
ROWS_CHUNK = 64


def _set_parent_death_signal(parent_pid: int) -> None:
    """Linux: SIGTERM when the parent dies; then make sure it is still alive (race)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        sys.exit(EXIT_ORPHANED)


class Recorder:
    """Preallocated per-step columns of one site: rows 0 … n_steps (row 0 = initial state)."""

    def __init__(self, n_steps: int, n_users: int, index: int, init: tuple[float, float, float, float]):
        rows = n_steps + 1
        self.index = index
        self.n_steps = n_steps
        self.x_device, self.v_device, self.x_copy, self.v_copy, self.f_coupling, self.f_coordination = (
            np.zeros(rows) for _ in range(6)
        )
        self.used_step = np.full((rows, n_users), -1, dtype=np.int64)
        self.t_ns = np.zeros(rows, dtype=np.int64)  # when the row's work started (now_ns)
        self.work_ns = np.zeros(rows, dtype=np.int64)  # take + step + publish
        self.others = [j for j in range(n_users) if j != index]
        self.x_device[0], self.v_device[0], self.x_copy[0], self.v_copy[0] = init
        self.steps_done = 0

    def arrays(self) -> dict[str, np.ndarray]:
        """Rows 0 … steps_done of every column of :data:`STREAM_FIELDS`."""
        n = self.steps_done + 1
        return {name: getattr(self, name)[:n] for name in STREAM_FIELDS}


def pack_arrays(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    return {
        name: {"dtype": a.dtype.str, "shape": list(a.shape), "data": np.ascontiguousarray(a).tobytes()}
        for name, a in arrays.items()
    }


def unpack_arrays(packed: dict[str, Any]) -> dict[str, np.ndarray]:
    return {
        name: np.frombuffer(d["data"], dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()
        for name, d in packed.items()
    }


def _percentiles_us(lateness_ns: np.ndarray) -> dict[str, float]:
    if lateness_ns.size == 0:
        return {"lateness_us_p50": 0.0, "lateness_us_p99": 0.0, "lateness_us_max": 0.0}
    p50, p99 = np.percentile(lateness_ns, [50, 99]) / 1000.0
    return {
        "lateness_us_p50": float(p50),
        "lateness_us_p99": float(p99),
        "lateness_us_max": float(lateness_ns.max() / 1000.0),
    }


class Peer:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.run_id = keys.check_run_id(args.run_id)
        self.index = args.index
        self.session = None
        self.phase = "joining"
        self.stop_requested = False
        self.exit_requested = False
        self.orchestrator_gone = False
        self.start_ns: int | None = None
        self.start_event = threading.Event()
        self.wake = threading.Event()
        self.present: set[str] = set()
        self.sent = 0
        self.received = 0
        self.result: bytes | None = None
        self.error: str | None = None
        self.cfg: dict | None = None
        self.inbox = None
        self.lateness_ns = np.zeros(0, dtype=np.int64)
        self._gone_lock = threading.Lock()  # gone_peers vs the inbox's creation (callback threads)
        self.gone_peers: set[int] = set()  # peers declared dead (ctl/gone or their token went)
        self.ctl_rejected = 0  # control messages that were not valid
        self._rows_sent = 0  # rows 0 … _rows_sent-1 streamed on rows/<i>
        self.fault = _parse_fault(getattr(args, "fault", None))
        self._raise_at = self.fault.get("raise_at")  # looked up once, not at every step

    # ------------------------------------------------------------ the state FIFO (loop thread)

    def _accept(self, sample, arrival_ns: int) -> None:
        """One sample of the state FIFO to the inbox, unless it is the local WAKE poke."""
        payload = sample.payload.to_bytes()
        if payload != WAKE:
            self.received += 1
            self._deliver(payload, arrival_ns)

    def _drain(self, arrival_ns: int) -> None:
        """Hand every sample queued in the state FIFO to the inbox, without blocking. Realtime:
        they were all there for this update, so they count as arrived by ``arrival_ns`` (its
        deadline); lockstep: 0 (arrival times are not used)."""
        try_recv = self._try_recv
        sample = try_recv()
        while sample is not None:
            self._accept(sample, arrival_ns)
            sample = try_recv()

    def _poke(self) -> None:
        """Wake the loop thread if it is blocked in the state FIFO's recv() (lockstep)."""
        pub = getattr(self, "wake_pub", None)
        if pub is not None:
            try:
                pub.put(WAKE)
            except Exception:  # noqa: BLE001 — the session may be closing
                pass

    def _make_inbox(self, start_ns: int | None) -> None:
        cfg = self.cfg
        inbox = Inbox(
            self.run_id,
            self.index,
            self.n_users,
            cfg["network"],
            float(cfg["rate_hz"]),
            self.n_steps,
            start_ns=start_ns,
            initial=(self.init[2], self.init[3]),
        )
        with self._gone_lock:
            for j in self.gone_peers:
                inbox.mark_gone(j)
            self.inbox = inbox
        self._deliver = inbox.deliver

    def _mark_gone(self, j) -> None:
        """Peer j died: never wait for it again; its last state received is held (see Inbox.mark_gone)."""
        if type(j) is not int or j == self.index or not 0 <= j < getattr(self, "n_users", 0):
            self.ctl_rejected += 1
            return
        with self._gone_lock:
            self.gone_peers.add(j)
            inbox = self.inbox
        if inbox is not None:
            inbox.mark_gone(j)
        self._poke()

    # ------------------------------------------------------------ Zenoh callbacks (Zenoh's threads)

    def _on_control(self, sample) -> None:
        # Strict: anything but a JSON object of the right shape is counted and ignored, so
        # garbage on ctl/* can neither crash nor start, stop or confuse a peer.
        what = str(sample.key_expr).rsplit("/", 1)[-1]
        try:
            body = json.loads(sample.payload.to_bytes())  # the orchestrator always sends an object
        except (ValueError, UnicodeDecodeError):
            body = None
        if not isinstance(body, dict):
            self.ctl_rejected += 1
            return
        if what == "start":
            t = body.get("start_ns")
            if self.start_ns is not None:
                return
            if type(t) is not int or abs(t - now_ns()) > 60_000_000_000:
                self.ctl_rejected += 1
                return
            self.start_ns = t
            self.start_event.set()
        elif what == "gone":
            self._mark_gone(body.get("peer"))
        elif what == "stop":
            self.stop_requested = True
            self.start_event.set()
        elif what == "exit":
            self.stop_requested = self.exit_requested = True
            self.start_event.set()
        self.wake.set()
        if self.stop_requested:
            self._poke()

    def _on_alive(self, sample) -> None:
        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.PUT:
            self.present.add(who)
        else:
            self.present.discard(who)
            if who == ORCHESTRATOR:
                self.orchestrator_gone = True
                self.stop_requested = True
                self.start_event.set()
            elif who.isdigit() and self.phase == "running":
                self._mark_gone(int(who))  # its session ended mid-run: it is dead
        self.wake.set()
        if self.orchestrator_gone:
            self._poke()

    def _on_trace_query(self, query) -> None:
        if self.result is not None:
            query.reply(keys.trace(self.run_id, self.index), self.result)
        else:
            query.reply_err(json.dumps({"phase": self.phase}).encode())

    # ------------------------------------------------------------ setup

    def _fetch_config(self) -> dict:
        if self.args.config:
            # A resolved config, as JSON: validation is the orchestrator's job, and a peer
            # never imports the orchestrator. A run's summary.json carries one under "config".
            with open(self.args.config, encoding="utf-8") as f:
                doc = json.load(f)
            return doc["config"] if isinstance(doc, dict) and isinstance(doc.get("config"), dict) else doc
        limit = self.args.config_timeout if self.args.config_timeout is not None else self.args.join_timeout
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            raw = query_one(self.session, keys.config(self.run_id), timeout_s=1.0)
            if raw is not None:
                return json.loads(raw)
            if self.stop_requested:
                break
            time.sleep(0.1)
        raise RuntimeError(
            f"cannot reach the orchestrator: no config at {keys.config(self.run_id)} "
            f"within {limit:g} s via {self.connect} (is --connect right?)"
        )

    def session_args(self) -> tuple[dict, list[str], list[str]]:
        """(zenoh section, listen, connect) of this peer's session: listen defaults to one
        ``tcp/127.0.0.1:<free port>``, multicast scouting stays off unless the section asks."""
        listen = self.args.listen or [loopback_endpoint(free_port())]
        # The session starts before the config is fetched, so the zenoh section (mode,
        # extra connect endpoints, raw options) comes on the command line: --zenoh JSON.
        zenoh_cfg = json.loads(self.args.zenoh) if self.args.zenoh else {}
        if self.args.mode:
            zenoh_cfg["mode"] = self.args.mode
        connect = list(self.args.connect)
        if self.fault.get("unreachable"):  # fault injection: a wrong orchestrator endpoint
            connect, zenoh_cfg = [loopback_endpoint(free_port())], {**zenoh_cfg, "connect": []}
        return zenoh_cfg, listen, connect

    def setup(self) -> None:
        zenoh_cfg, listen, self.connect = self.session_args()
        try:
            self.session = open_session(zenoh_cfg, listen=listen, connect=self.connect)
        except Exception as exc:
            raise RuntimeError(
                f"cannot open the Zenoh session (listen {listen}, connect {self.connect}): {exc} (is the port taken?)"
            ) from None
        self.alive_sub = self.session.liveliness().declare_subscriber(
            keys.alive(self.run_id), self._on_alive, history=True
        )
        self.ctl_sub = self.session.declare_subscriber(keys.control(self.run_id), self._on_control)
        self.cfg = cfg = self._fetch_config()
        self.n_users = n = len(users_of(cfg))
        if not 0 <= self.index < n:
            raise ValueError(f"--index must be in 0 … {n - 1}, got {self.index}")
        self.n_steps = config_steps(cfg)
        self.clock_kind = cfg.get("clock", "realtime")
        self.params = site_params(cfg, self.index)
        self.integrator = cfg.get("integrator", "forward_euler")
        self.init = init = initial_state(cfg, self.index)
        self.state = SiteState(*init)
        self.rec = Recorder(self.n_steps, n, self.index, init)
        self.period_ns = _period_ns(cfg["rate_hz"])
        if self.clock_kind == "lockstep":
            self._make_inbox(None)
        # Both clocks: a Rust-side FIFO drained by the loop thread itself, so no other Python
        # thread takes the GIL during the run (a callback thread preempted while it holds the
        # GIL would stall the 1 kHz loop for a whole scheduler slice) and lockstep needs no
        # thread hand-off per message. Realtime drains it at each tick; lockstep drains it and
        # blocks in recv() while a needed state is missing. The state publisher sends to
        # remote sessions only, so the subscriber takes any origin: the local wake poke
        # (svo/wake<i>, from ctl/stop|exit|gone and liveliness callbacks) unblocks recv();
        # signals (SIGTERM) interrupt it too.
        self.state_sub = self.session.declare_subscriber(
            keys.svo_state(self.run_id), zenoh.handlers.FifoChannel(1 << 16)
        )
        self._try_recv, self._recv = self.state_sub.handler.try_recv, self.state_sub.handler.recv
        self.pub = state_publisher(self.session, keys.svo_state(self.run_id, self.index))
        self.wake_pub = local_publisher(self.session, keys.svo_state(self.run_id, f"wake{self.index}"))
        self.status_pub = control_publisher(self.session, keys.status(self.run_id, self.index))
        self.rows_pub = control_publisher(self.session, keys.rows(self.run_id, self.index))
        self.trace_q = self.session.declare_queryable(keys.trace(self.run_id, self.index), self._on_trace_query)
        self.token = self.session.liveliness().declare_token(keys.alive(self.run_id, self.index))

    # ------------------------------------------------------------ status

    def _peers_seen(self) -> list[int]:
        return sorted(int(p) for p in self.present if p.isdigit() and int(p) != self.index)

    def status(self, **extra) -> None:
        body = {
            "index": self.index,
            "phase": self.phase,
            "pid": os.getpid(),
            "step": self.rec.steps_done,
            "n_steps": self.n_steps,
            "misses": self._clock.misses if self._clock else 0,
            "sent": self.sent,
            "received": self.received,
            "seen": self._peers_seen(),
            "gone": sorted(self.gone_peers),
            **extra,
        }
        self.status_pub.put(json.dumps(body).encode())

    def stream_rows(self) -> None:
        """Publish the rows recorded since the last call on ``rows/<i>`` (msgpack
        {"index", "from", "arrays"}), so the orchestrator keeps this peer's trace up to the
        last chunk even if the process dies. Called from the loop thread every ROWS_EVERY
        steps (no extra thread competing for the GIL); rows 0 … steps_done are complete."""
        try:
            rec = self.rec
            end = rec.steps_done + 1
            start = self._rows_sent
            while start < end:
                stop = min(end, start + ROWS_CHUNK)
                arrays = {name: getattr(rec, name)[start:stop] for name in STREAM_FIELDS}
                self.rows_pub.put(msgpack.packb({"index": self.index, "from": start, "arrays": pack_arrays(arrays)}))
                start = stop
            self._rows_sent = end
        except Exception:  # noqa: BLE001 — streaming must never cost the run
            pass

    _clock: RealtimeClock | None = None

    def _orphaned(self) -> bool:
        return self.orchestrator_gone or (self.args.parent_pid is not None and os.getppid() != self.args.parent_pid)

    def join(self) -> bool:
        """Announce status until every other peer is seen and ``ctl/start`` arrives."""
        others = set(range(self.n_users)) - {self.index}
        deadline = time.monotonic() + self.args.join_timeout
        while not self.start_event.is_set():
            if self._orphaned():
                self.stop_requested = True
                return False
            self.phase = "ready" if others <= set(self._peers_seen()) else "joining"
            self.status()
            if time.monotonic() > deadline:
                self.error = f"not started within {self.args.join_timeout:g} s (peers seen: {self._peers_seen()})"
                return False
            self.start_event.wait(0.1)
        return not self.stop_requested

    # ------------------------------------------------------------ the loops

    def _publish(self, k: int, t: int) -> None:
        self.pub.put(encode_state(self.run_id, self.index, k, self.state.x_copy, self.state.v_copy, t))
        self.sent += 1

    def _update(self, k: int, t: int) -> None:
        """Update producing state k: newest usable neighbour states, one step, publish, record."""
        rec = self.rec
        if k == self._raise_at:
            raise RuntimeError(f"injected fault at step {k}")
        steps, xs, vs = self.inbox.take(k)
        s, f = step(self.params, self.state, neighbour_mean(xs), neighbour_mean(vs), self.integrator)
        self.state = s
        self._publish(k, t)
        rec.x_device[k], rec.v_device[k], rec.x_copy[k], rec.v_copy[k] = s
        rec.f_coupling[k], rec.f_coordination[k] = f
        row = rec.used_step[k]
        for j, used in zip(rec.others, steps, strict=False):
            row[j] = used
        rec.t_ns[k] = t
        rec.steps_done = k

    def run_realtime(self) -> None:
        self._make_inbox(self.start_ns)
        self.sched_policy = tune_for_realtime()
        clock = self._clock = RealtimeClock(self.start_ns, self.period_ns, self.n_steps)
        status_every = max(1, int(round(float(self.cfg["rate_hz"]) / 10)))
        rec = self.rec
        t0 = clock.wait(0)
        rec.t_ns[0] = t0
        self._publish(0, t0)
        start, period = clock.start_ns, clock.period_ns
        for k in range(1, self.n_steps + 1):
            t = clock.wait(k)  # never before the deadline
            self._drain(start + k * period)  # integer ns, as the Inbox's deadlines
            self._update(k, t)
            rec.work_ns[k] = now_ns() - t
            if k % status_every == 0:
                if self.stop_requested or self._orphaned():
                    break
                lat = clock.lateness_ns[max(1, k - status_every + 1) : k + 1]
                self.status(late_us_max=float(lat.max()) / 1000.0)
            elif self.stop_requested:
                break
            if k % ROWS_EVERY == 0:
                self.stream_rows()
        time.sleep(0.1)  # the neighbours' last states are on their way: count them too,
        self._drain(min(now_ns(), start + (rec.steps_done + 1) * period))  # as arrived by the next tick
        self.lateness_ns = clock.lateness_ns[1 : rec.steps_done + 1]

    def run_lockstep(self) -> None:
        t_status = time.monotonic()
        self._publish(0, now_ns())
        rec = self.rec
        recv, missing = self._recv, self.inbox.missing
        for k in range(1, self.n_steps + 1):
            self._drain(0)  # everything queued, without blocking
            while missing(k):  # a needed state is still on its way: block for it
                if self.stop_requested or self._orphaned():
                    break
                self._accept(recv(), 0)  # woken by a state, a WAKE poke, or a signal
            if self.stop_requested or self._orphaned():
                break
            t = now_ns()
            self._update(k, t)
            rec.work_ns[k] = now_ns() - t
            if k % ROWS_EVERY == 0:
                self.stream_rows()
            if (k & 63) == 0 and time.monotonic() - t_status > 0.1:
                t_status = time.monotonic()
                self.status()
        self.lateness_ns = np.zeros(0, dtype=np.int64)

    # ------------------------------------------------------------ results

    def pack_result(self, wall_s: float) -> bytes:
        stats = {
            "index": self.index,
            "pid": os.getpid(),
            "clock": self.clock_kind,
            "steps": self.rec.steps_done,
            "n_steps": self.n_steps,
            "deadline_misses": self._clock.misses if self._clock else 0,
            **_percentiles_us(self.lateness_ns),
            "messages_sent": self.sent,
            "messages_received": self.received,
            "sched": getattr(self, "sched_policy", "other"),
            "wall_s": wall_s,
            "interrupted": self.rec.steps_done < self.n_steps,
            "orphaned": self.orchestrator_gone,
            "error": self.error,
            "gone": sorted(self.gone_peers),
            "ctl_rejected": self.ctl_rejected,
        }
        try:
            links = self.inbox.link_stats()
        except Exception as exc:  # the stats must never cost the trace
            links = [{"error": repr(exc)}]
        try:
            rejected = self.inbox.rejected()
        except Exception:
            rejected = {}
        arrays = self.rec.arrays()
        arrays["lateness_ns"] = (
            np.concatenate([[0], self.lateness_ns]).astype(np.int64)
            if self.lateness_ns.size
            else np.zeros(arrays["x_copy"].shape[0], dtype=np.int64)
        )
        return msgpack.packb(
            {"stats": stats, "links": links, "rejected": rejected, "arrays": pack_arrays(arrays)},
            default=_msgpack_default,
        )

    def run(self) -> int:
        self.setup()
        if not self.join():
            self.phase = "stopped"
            self.status(error=self.error)
            return EXIT_ORPHANED if self._orphaned() else EXIT_ERROR
        self.phase = "running"
        self.status()
        print(f"peer {self.index}: running ({self.clock_kind}, {self.n_steps} steps)", flush=True)
        self.stream_rows()  # row 0 (the initial state): even a peer killed at once has a trace
        gc.collect()
        gc.disable()
        t_wall = time.monotonic()
        try:
            if self.clock_kind == "lockstep":
                self.run_lockstep()
            else:
                self.run_realtime()
        except BaseException as exc:  # an error in the loop, or SIGTERM: say so, keep the rows
            self.phase = "failed"
            self.error = f"{type(exc).__name__}: {exc}"
            self.stream_rows()
            try:
                self.status(error=self.error)
            except Exception:
                pass
            raise
        finally:
            gc.enable()
        self.stream_rows()
        wall_s = time.monotonic() - t_wall
        self.phase = "done" if self.rec.steps_done == self.n_steps else "stopped"
        self.result = self.pack_result(wall_s)
        self.status(misses=self._clock.misses if self._clock else 0)
        # Serve the trace until told to exit, the orchestrator goes away, or --linger passes.
        deadline = time.monotonic() + self.args.linger
        last = 0.0
        while not self.exit_requested and not self._orphaned() and time.monotonic() < deadline:
            if time.monotonic() - last > 0.5:
                last = time.monotonic()
                self.status()
            self.wake.wait(0.1)
            self.wake.clear()
        return EXIT_ORPHANED if self._orphaned() and not self.exit_requested else EXIT_OK

    def close(self) -> None:
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                pass


def _msgpack_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not serialisable: {type(obj).__name__}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="peer", description="One user site of a haptic-coop run (see README).")
    p.add_argument("--run-id", required=True, help="the run's id, as printed by `orchestrator run`")
    p.add_argument("--index", required=True, type=int, help="this site's user index, 0-based")
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447 (the orchestrator's); repeatable",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (default: tcp/127.0.0.1:<free port>); repeatable",
    )
    p.add_argument("--mode", choices=["peer", "client"], help="Zenoh mode (default: the --zenoh section's, else peer)")
    p.add_argument(
        "--zenoh",
        metavar="JSON",
        help="the config's zenoh section as JSON (mode, connect, multicast_scouting, options)",
    )
    p.add_argument(
        "--config", help="read the resolved config (JSON, e.g. a run's summary.json) instead of asking the orchestrator"
    )
    p.add_argument("--parent-pid", type=int, help="exit when this process (the launcher) dies")
    p.add_argument("--join-timeout", type=float, default=60.0, help="seconds to wait for config and start")
    p.add_argument(
        "--config-timeout",
        type=float,
        default=None,
        help="seconds to wait for the orchestrator's config (default: --join-timeout)",
    )
    p.add_argument("--fault", help=argparse.SUPPRESS)  # tests: raise_at:K, unreachable
    p.add_argument("--linger", type=float, default=120.0, help="seconds to serve the trace after the run")
    return p


def _parse_fault(spec: str | None) -> dict:
    """Fault injection for the tests: ``raise_at:K`` (an exception in the loop at update K),
    ``unreachable`` (connect to a dead endpoint instead of the orchestrator's); comma-separated."""
    out: dict = {}
    for part in (spec or "").split(","):
        name, _, value = part.strip().partition(":")
        if name == "raise_at":
            out[name] = int(value)
        elif name == "unreachable":
            out[name] = True
        elif name:
            raise ValueError(f"unknown --fault {name!r}")
    return out


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.parent_pid is not None:
        _set_parent_death_signal(args.parent_pid)
    try:
        keys.check_run_id(args.run_id)
    except ValueError as exc:
        print(f"peer: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    # SIGTERM (launcher's kill, PDEATHSIG) → orderly stop through KeyboardInterrupt-like path.
    signal.signal(signal.SIGTERM, _terminate)
    peer = Peer(args)
    try:
        return peer.run()
    except KeyboardInterrupt:
        return 130
    except SystemExit as exc:
        return int(exc.code or 0)
    except Exception as exc:
        print(f"peer {args.index}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        if os.environ.get("HAPTIC_DEBUG"):
            raise
        return EXIT_ERROR
    finally:
        peer.close()


if __name__ == "__main__":
    sys.exit(main())
