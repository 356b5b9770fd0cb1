"""The orchestrator's side of the Zenoh protocol (see peer/main.py): serve the config, watch
the peers join, start and stop them, and fetch every peer's trace over a queryable (so it
works when peers run on other hosts), then assemble the N peers' columns into one Trace.
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import zenoh

from network import keys
from network.transport import control_publisher, open_session
from orchestrator.reference import Trace
from peer.main import ORCHESTRATOR, unpack_arrays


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
        self.session = open_session(cfg.get("zenoh"), listen=listen)
        self._config_bytes = json.dumps(cfg).encode()
        self.config_q = self.session.declare_queryable(keys.config(run_id), self._on_config_query)
        self.status_sub = self.session.declare_subscriber(keys.status(run_id), self._on_status)
        self.alive_sub = self.session.liveliness().declare_subscriber(keys.alive(run_id), self._on_alive, history=True)
        self.ctl = {what: control_publisher(self.session, keys.control(run_id, what)) for what in ("start", "stop", "exit")}
        self.token = self.session.liveliness().declare_token(keys.alive(run_id, ORCHESTRATOR))

    # ------------------------------------------------------------ callbacks

    def _on_config_query(self, query) -> None:
        query.reply(keys.config(self.run_id), self._config_bytes)

    def _on_status(self, sample) -> None:
        try:
            body = json.loads(sample.payload.to_bytes())
            i = int(body["index"])
        except (ValueError, KeyError, TypeError):
            return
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
        from peer.clock import now_ns
        start_ns = now_ns() + int(lead_s * 1e9)
        self.ctl["start"].put(json.dumps({"start_ns": start_ns}).encode())
        return start_ns

    def stop(self) -> None:
        self.ctl["stop"].put(b"{}")

    def exit(self) -> None:
        self.ctl["exit"].put(b"{}")

    def phases(self) -> dict[int, str]:
        return {i: s.get("phase", "?") for i, s in self.status.items()}

    def fetch(self, index: int, timeout_s: float = 10.0) -> PeerResult | None:
        """The trace of one peer, once it has finished (retries while it reports still running)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            left = max(0.5, deadline - time.monotonic())
            for reply in self.session.get(keys.trace(self.run_id, index), timeout=min(left, 5.0)):
                if reply.ok is not None:
                    body = msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False)
                    return PeerResult(index, body["stats"], body.get("links", []), body.get("rejected", {}),
                                      unpack_arrays(body["arrays"]))
            time.sleep(0.05)
        return None

    def fetch_all(self, timeout_s: float = 10.0) -> list[PeerResult | None]:
        return [self.fetch(i, timeout_s) for i in range(self.n)]

    def close(self) -> None:
        try:
            self.session.close()
        except Exception:
            pass


def assemble(cfg: dict, results: list[PeerResult | None]) -> tuple[Trace, int]:
    """The N peers' recorded columns as one Trace, cut to the steps every peer completed."""
    n = len(cfg["users"])
    have = [r for r in results if r is not None]
    steps = min((int(r.stats["steps"]) for r in have), default=0) if len(have) == n else 0
    rows = steps + 1
    cols = {name: np.full((rows, n), np.nan) for name in
            ("x_device", "v_device", "x_copy", "v_copy", "f_coupling", "f_coordination")}
    used = np.full((rows, n, n), -1, dtype=np.int64)
    for r in have:
        a = r.arrays
        for name in cols:
            cols[name][:, r.index] = a[name][:rows]
        used[:, r.index, :] = a["used_step"][:rows]
        used[:, r.index, r.index] = -1
    t = np.arange(rows) / float(cfg["rate_hz"])
    return Trace(t, cols["x_device"], cols["v_device"], cols["x_copy"], cols["v_copy"],
                 cols["f_coupling"], cols["f_coordination"], used), steps
