"""Run a command tied to this process's stdin: when stdin closes, the command's process group ends.

    python -m peer.process.tether -- python -m peer --run-id R --index 2 ...

The orchestrator's ssh launcher runs every remote peer under it. A remote command has no
``--parent-pid`` to watch (its parent is sshd), and sshd does not signal a command without
a terminal when the session ends; but it closes the command's stdin. So the tether:

1. reads one line from stdin first: a JSON object ``{"env": {NAME: VALUE}}`` added to the
   command's environment (so nothing the launcher hands over needs the command line, which
   every user of the remote host can read in ``ps``); an empty line: nothing to add;
2. starts the command in its own process group, with PR_SET_PDEATHSIG (SIGTERM) so it
   ends even if the tether is SIGKILLed;
3. when stdin reaches EOF (the orchestrator closed it, or ssh / the orchestrator died), or
   on SIGTERM / SIGHUP / SIGINT: SIGTERM to the command's group, SIGKILL after
   ``GRACE_S``;
4. exits with the command's status (128 + N if signal N ended it), which ssh hands back.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import threading

GRACE_S = 2.0  # SIGTERM → SIGKILL
USAGE = 2


def read_preamble(stream) -> dict[str, str] | None:
    """The environment added by the first stdin line; None if stdin is already closed."""
    line = stream.readline()
    if not line:
        return None
    text = line.decode("utf-8", "replace").strip() if isinstance(line, bytes) else line.strip()
    if not text:
        return {}
    doc = json.loads(text)
    env = doc.get("env", {}) if isinstance(doc, dict) else None
    if not isinstance(env, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in env.items()):
        raise ValueError('the first stdin line must be {"env": {NAME: VALUE, ...}}')
    return env


def _die_with_parent() -> None:  # runs in the child between fork and exec (the tether has no threads yet)
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1


def end_group(child: subprocess.Popen, grace_s: float = GRACE_S) -> None:
    """SIGTERM the child's process group, SIGKILL it if still there after ``grace_s``."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, grace_s)):
        try:
            os.killpg(child.pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        try:
            child.wait(wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def status_of(returncode: int) -> int:
    """A Popen return code as a shell would report it (signal N → 128 + N)."""
    return 128 - returncode if returncode < 0 else returncode


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["--"]:
        args = args[1:]
    if not args:
        print("usage: python -m peer.process.tether -- COMMAND [ARG ...]", file=sys.stderr)
        return USAGE
    try:
        extra = read_preamble(sys.stdin.buffer)
    except ValueError as exc:
        print(f"tether: {exc}", file=sys.stderr)
        return USAGE
    if extra is None:  # the session is gone before it began
        return 128 + signal.SIGHUP
    child = subprocess.Popen(
        args,
        stdin=subprocess.DEVNULL,
        env={**os.environ, **extra},
        start_new_session=True,
        preexec_fn=_die_with_parent,
    )
    ending = threading.Event()

    def stop(*_):
        ending.set()

    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        signal.signal(sig, stop)

    def watch_stdin() -> None:
        while sys.stdin.buffer.read(4096):
            pass  # anything after the preamble is ignored; only EOF matters
        ending.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    while child.poll() is None:
        if ending.wait(0.05):
            end_group(child)
            break
    child.wait()
    return status_of(child.returncode)


def run() -> None:
    """``python -m``'s entry: exit without the interpreter's shutdown, which would wait for the
    stdin reader thread's lock (a daemon thread blocked in read()) and abort."""
    status = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":
    run()
