"""Launching and supervising the N peer processes of a run.

Each peer is its own OS process in its own session (``start_new_session``: a Ctrl-C in the
terminal reaches only the orchestrator, which then stops the peers in order and still
collects what they recorded). Every peer gets ``--parent-pid`` (PR_SET_PDEATHSIG + a
parent check on its side), so none outlives the orchestrator even on SIGKILL; and
:meth:`PeerGroup.kill` (called from ``__exit__``, atexit, and on SIGTERM/SIGHUP via
:func:`install_signal_handlers`) sends SIGTERM to every process group, then SIGKILL.

Supervision is by exit code: :meth:`PeerGroup.exited` lists the peers that ended and how,
so a caller can tell "peer 2 died with status 1 at step 812" from "never came".
"""

from __future__ import annotations

import atexit
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from network.transport import free_ports, loopback_endpoint


@dataclass
class PeerProcess:
    index: int
    argv: list[str]
    log_path: Path | None
    popen: subprocess.Popen | None = None
    external: bool = False  # started by hand elsewhere: not ours to spawn or kill

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None

    def returncode(self) -> int | None:
        return self.popen.poll() if self.popen else None


def peer_command(
    run_id: str,
    index: int,
    connect: Sequence[str],
    listen: Sequence[str] | None = None,
    zenoh_cfg: dict[str, Any] | None = None,
    parent_pid: int | None = None,
    python: str | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """argv of one peer (``python -m peer ...``; ``peer ...`` by hand is the same)."""
    argv = [python or sys.executable, "-m", "peer", "--run-id", run_id, "--index", str(index)]
    for ep in connect:
        argv += ["--connect", ep]
    for ep in listen or ():
        argv += ["--listen", ep]
    if zenoh_cfg:
        zc = {k: v for k, v in zenoh_cfg.items() if k != "listen"}
        argv += ["--zenoh", json.dumps(zc, separators=(",", ":"))]
    if parent_pid is not None:
        argv += ["--parent-pid", str(parent_pid)]
    return argv + list(extra)


_LIVE_GROUPS: list["PeerGroup"] = []


def _kill_all_at_exit() -> None:
    for g in list(_LIVE_GROUPS):
        g.kill()


atexit.register(_kill_all_at_exit)


class PeerGroup:
    """The peers of one run: spawn, watch, stop. Use as a context manager."""

    def __init__(
        self,
        run_id: str,
        n_users: int,
        connect: Sequence[str],
        zenoh_cfg: dict | None = None,
        log_dir: Path | None = None,
        external: Sequence[int] = (),
        host: str = "127.0.0.1",
        extra_args: Sequence[str] = (),
        per_peer: dict[int, Sequence[str]] | None = None,
    ):
        self.run_id = run_id
        ports = free_ports(n_users, host)
        self.peers: list[PeerProcess] = []
        for i in range(n_users):
            argv = peer_command(
                run_id,
                i,
                connect,
                [loopback_endpoint(ports[i])] if host == "127.0.0.1" else [f"tcp/{host}:{ports[i]}"],
                zenoh_cfg,
                os.getpid(),
                extra=[*extra_args, *(per_peer or {}).get(i, ())],
            )
            log = Path(log_dir) / f"peer-{i}.log" if log_dir else None
            self.peers.append(PeerProcess(i, argv, log, external=i in set(external)))
        self._logs: list[Any] = []

    def __enter__(self) -> "PeerGroup":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.kill()

    def start(self) -> None:
        _LIVE_GROUPS.append(self)
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        for p in self.peers:
            if p.external:
                continue
            if p.log_path:
                p.log_path.parent.mkdir(parents=True, exist_ok=True)
                out = open(p.log_path, "wb")
                self._logs.append(out)
            else:
                out = subprocess.DEVNULL
            p.popen = subprocess.Popen(
                p.argv,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env=env,
                close_fds=True,
            )

    def exited(self) -> dict[int, int]:
        """{index: exit status} of the launched peers that have ended so far."""
        out = {}
        for p in self.peers:
            rc = p.returncode()
            if rc is not None:
                out[p.index] = rc
        return out

    def wait(self, timeout_s: float) -> bool:
        """Wait for every launched peer to exit by itself; True if they all did."""
        deadline = time.monotonic() + timeout_s
        for p in self.peers:
            if p.popen is None:
                continue
            try:
                p.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def kill(self, grace_s: float = 2.0) -> None:
        """SIGTERM every peer's process group, SIGKILL what is left after ``grace_s``. Idempotent."""
        live = [p for p in self.peers if p.popen is not None and p.popen.poll() is None]
        for p in live:
            _signal_group(p.popen.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in live:
            try:
                p.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p.popen.pid, signal.SIGKILL)
                try:
                    p.popen.wait(2.0)
                except subprocess.TimeoutExpired:
                    pass
        for p in self.peers:  # stragglers in the groups (a peer's own children, if any)
            if p.popen is not None:
                _signal_group(p.popen.pid, signal.SIGKILL)
        for f in self._logs:
            try:
                f.close()
            except OSError:
                pass
        self._logs.clear()
        if self in _LIVE_GROUPS:
            _LIVE_GROUPS.remove(self)

    def pids(self) -> dict[int, int | None]:
        """{index: process id} of the peers launched here (None: external, or not started)."""
        return {p.index: p.pid for p in self.peers}

    def exit_codes(self) -> dict[int, int | None]:
        return {p.index: p.returncode() for p in self.peers}

    def log_tail(self, index: int, lines: int = 5) -> str:
        p = self.peers[index]
        if not p.log_path or not p.log_path.exists():
            return ""
        text = p.log_path.read_text(errors="replace").strip().splitlines()
        return " | ".join(text[-lines:])


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


_INTERRUPTS_HELD = 0
_INTERRUPT_PENDING = False


def _interrupt(signum, frame):
    global _INTERRUPT_PENDING
    if _INTERRUPTS_HELD:  # inside the clean-up: remember it, do not cut it short
        _INTERRUPT_PENDING = True
        return
    raise KeyboardInterrupt


def install_signal_handlers() -> None:
    """SIGINT / SIGTERM / SIGHUP to the orchestrator: KeyboardInterrupt, so the run's
    ``finally`` blocks stop and kill the peers and write what was collected; during that
    clean-up (:func:`ignore_interrupts`) further signals are held, not raised."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, _interrupt)
        except (ValueError, OSError):  # not the main thread
            pass


class ignore_interrupts:
    """Context manager: signals handled by :func:`install_signal_handlers` do not raise inside."""

    def __enter__(self):
        global _INTERRUPTS_HELD
        _INTERRUPTS_HELD += 1
        return self

    def __exit__(self, *exc):
        global _INTERRUPTS_HELD
        _INTERRUPTS_HELD -= 1
        return False
