"""The peers' output, through the orchestrator: a peer never writes a file itself.

Each launched peer's stdout and stderr are one pipe, read here by one thread for all peers
(a selector), so a peer's ``print`` can never fail or block because of the disk: the pipe
is always drained. What is read goes to ``peer-<i>.log`` in the run's log folder when it
can (a write error, a full disk say, stops that file: the bytes not written are counted,
never retried) and, whatever happens to the file, the last :data:`TAIL_LINES` lines of each
peer stay in memory, so the error of a peer that failed to start is quoted even when no
log could be written.
"""

from __future__ import annotations

import os
import re
import selectors
import threading
from collections import deque
from pathlib import Path
from typing import IO

TAIL_LINES = 40
_CHUNK = 65536
# A line of Zenoh's own log (tracing): "2026-12-14T19:55:23.105190Z ERROR net-0 ThreadId(04) zenoh_…"
_ZENOH_LOG = re.compile(r"^\d{4}-\d\d-\d\dT[\d:.]+Z\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class _Stream:
    """One peer's pipe: its log file (None once it failed), the tail, the count of bytes lost."""

    def __init__(self, index: int, path: Path | None):
        self.index = index
        self.path = path
        self.file: IO[bytes] | None = None
        self.write_error: str | None = None
        self.lost_bytes = 0
        self.tail: deque[str] = deque(maxlen=TAIL_LINES)
        self.partial = b""
        self.ended = threading.Event()  # the pipe's EOF was read (or the pump stopped)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                self.file = open(path, "wb")  # noqa: SIM115 — closed in LogPump.close
            except OSError as exc:
                self.write_error = exc.strerror or type(exc).__name__

    def take(self, data: bytes) -> None:
        lines = (self.partial + data).split(b"\n")
        self.partial = lines.pop()
        for line in lines:
            self.tail.append(_ANSI.sub("", line.decode(errors="replace")).rstrip())
        if self.file is None:
            self.lost_bytes += len(data)
            return
        try:
            self.file.write(data)
            self.file.flush()
        except OSError as exc:
            self.write_error = exc.strerror or type(exc).__name__
            self.lost_bytes += len(data)
            self.close()

    def close(self) -> None:
        self.ended.set()
        if self.partial:
            self.tail.append(self.partial.decode(errors="replace").rstrip())
            self.partial = b""
        if self.file is not None:
            try:
                self.file.close()
            except OSError as exc:
                self.write_error = self.write_error or exc.strerror or type(exc).__name__
            self.file = None


class LogPump:
    """Reads every peer's output pipe on one thread; see the module docstring."""

    def __init__(self) -> None:
        self._sel = selectors.DefaultSelector()
        self._streams: dict[int, _Stream] = {}
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = os.pipe()
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)
        self._thread: threading.Thread | None = None
        self._closing = False

    def add(self, index: int, pipe: IO[bytes], log_path: Path | None) -> None:
        """Drain ``pipe`` (a peer's stdout + stderr) into ``log_path`` (None: memory only)."""
        stream = _Stream(index, log_path)
        with self._lock:
            self._streams[index] = stream
            self._sel.register(pipe.fileno(), selectors.EVENT_READ, (stream, pipe))
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="peer-logs", daemon=True)
            self._thread.start()
        os.write(self._wake_w, b"x")

    def _run(self) -> None:
        while True:
            with self._lock:
                if self._closing and len(self._sel.get_map()) <= 1:
                    return
            try:
                ready = self._sel.select(timeout=0.5)
            except (OSError, ValueError):  # closed under us by close() after its timeout
                return
            for key, _ in ready:
                if key.data is None:
                    os.read(self._wake_r, 4096)
                    continue
                stream, pipe = key.data
                try:
                    data = os.read(key.fd, _CHUNK)
                except OSError:
                    data = b""
                if data:
                    with self._lock:  # tail() copies the deque from another thread
                        stream.take(data)
                    continue
                with self._lock:  # EOF: the peer and everything it started have closed the pipe
                    self._sel.unregister(key.fd)
                    stream.close()
                pipe.close()

    def tail(self, index: int) -> list[str]:
        """The last lines peer ``index`` wrote (ANSI colours removed), oldest first."""
        with self._lock:
            stream = self._streams.get(index)
            return list(stream.tail) if stream else []

    def wait_end(self, index: int, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until peer ``index``'s output has been read to its end (a
        process seen to exit may still have bytes in the pipe: its last words); True if it has."""
        with self._lock:
            stream = self._streams.get(index)
        return stream is None or stream.ended.wait(timeout_s)

    def problems(self) -> dict[int, dict]:
        """{index: {"log", "error", "lost_bytes"}} of the peers whose log could not be written whole."""
        with self._lock:
            return {
                i: {"log": str(s.path), "error": s.write_error, "lost_bytes": s.lost_bytes}
                for i, s in self._streams.items()
                if s.write_error is not None and s.path is not None
            }

    def close(self, timeout_s: float = 2.0) -> None:
        """Wait up to ``timeout_s`` for the pipes' ends (the peers exited), then stop."""
        with self._lock:
            if self._closing:
                return
            self._closing = True
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout_s)
        with self._lock:
            for key in list(self._sel.get_map().values()):
                if key.data is not None:
                    stream, pipe = key.data
                    stream.close()
                    pipe.close()
            self._sel.close()
        os.close(self._wake_r)
        os.close(self._wake_w)


def error_line(lines: list[str], index: int) -> str:
    """What a peer said about its failure: its own ``peer <i>: error: …`` line if it wrote one,
    else its last lines that are not Zenoh's transport log; "" if there are none."""
    own = [line for line in lines if line.startswith((f"peer {index}: error:", "peer: error:"))]
    if own:
        return own[-1]
    ours = [line for line in lines if line.strip() and not _ZENOH_LOG.match(line)]
    return " | ".join(ours[-3:])
