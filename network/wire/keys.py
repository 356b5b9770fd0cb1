"""Zenoh key expressions of a run. Everything a run says lives under ``haptic/<run_id>/``,
so two runs on one machine (or one Zenoh network) never hear each other."""

from __future__ import annotations

import re

PREFIX = "haptic"
RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")  # use with fullmatch ("$" would let a trailing newline in)


def check_run_id(run_id: str) -> str:
    """Run ids become key-expression chunks: letters, digits, '_' and '-' only."""
    if not RUN_ID.fullmatch(run_id):
        raise ValueError(f"run id must be 1-64 of [A-Za-z0-9_-], got {run_id!r}")
    return run_id


def svo_state(run_id: str, peer: int | str = "*") -> str:
    """A peer's SVO copy state, published every step (msgpack, see network.codec)."""
    return f"{PREFIX}/{run_id}/svo/{peer}"


def alive(run_id: str, peer: int | str = "*") -> str:
    """Liveliness token a peer declares once its session is up and subscribed."""
    return f"{PREFIX}/{run_id}/alive/{peer}"


def control(run_id: str, what: str = "*") -> str:
    """Orchestrator → peers: ``start`` (common start time), ``stop``, ``exit``, ``gone`` (a peer died)."""
    return f"{PREFIX}/{run_id}/ctl/{what}"


def status(run_id: str, peer: int | str = "*") -> str:
    """Peer → orchestrator: periodic loop health (step, lateness, misses)."""
    return f"{PREFIX}/{run_id}/status/{peer}"


def rows(run_id: str, peer: int | str = "*") -> str:
    """Peer → orchestrator: the recorded rows streamed during the run, ~10 Hz (msgpack chunks), so
    the trace of a peer that dies is kept up to its last chunk."""
    return f"{PREFIX}/{run_id}/rows/{peer}"


def trace(run_id: str, peer: int | str = "*") -> str:
    """Queryable on each peer: its recorded trace and statistics, fetched at the end of a run."""
    return f"{PREFIX}/{run_id}/trace/{peer}"


def config(run_id: str) -> str:
    """Queryable on the orchestrator: the run's resolved config (JSON), so a peer started by
    hand on another host needs only the run id, its index and an endpoint."""
    return f"{PREFIX}/{run_id}/config"


def join(run_id: str, peer: int | str = "*") -> str:
    """Queryable on the orchestrator: a peer asks to take index ``peer`` (its config digest,
    pid, session id); the reply accepts it or refuses it, naming why."""
    return f"{PREFIX}/{run_id}/join/{peer}"
