"""Run a command tied to this process's stdin: when stdin closes, the command's process group ends.

    python -m haptic_coop.peer.process.tether -- python -m haptic_coop.peer --run-id R --index 2 ...

The orchestrator's ssh launcher runs every remote peer under it. A remote command has no
``--parent-pid`` to watch (its parent is sshd), and sshd does not signal a command without
a terminal when the session ends; but it closes the command's stdin. So the tether:

1. reads one line from stdin first: a JSON object ``{"env": {NAME: VALUE}, "files": {NAME:
   CONTENT}}``: ``env`` is added to the command's environment (so nothing the launcher hands
   over needs the command line, which every user of the remote host can read in ``ps``);
   each of ``files`` (optional; the run's credentials) is written to a file of its own in a
   private folder (0700, the file 0600) whose path becomes variable NAME, and the folder is
   removed when the command ends; an empty line: nothing to add;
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
import shutil
import signal
import subprocess
import sys
import tempfile
import threading

GRACE_S = 2.0  # SIGTERM → SIGKILL
USAGE = 2


def read_preamble(stream) -> dict[str, str] | None:
    """The environment added by the first stdin line; None if stdin is already closed.
    ``files`` are written to private files (:func:`write_private`) named in the environment."""
    line = stream.readline()
    if not line:
        return None
    text = line.decode("utf-8", "replace").strip() if isinstance(line, bytes) else line.strip()
    if not text:
        return {}
    doc = json.loads(text)
    env = doc.get("env", {}) if isinstance(doc, dict) else None
    files = doc.get("files", {}) if isinstance(doc, dict) else None
    if not all(
        isinstance(d, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in d.items())
        for d in (env, files)
    ):
        raise ValueError('the first stdin line must be {"env": {NAME: VALUE, ...}, "files": {NAME: CONTENT, ...}}')
    assert env is not None and files is not None
    return {**env, **write_private(files)} if files else env


_PRIVATE_DIRS: list[str] = []  # removed when the command has ended


def write_private(files: dict[str, str]) -> dict[str, str]:
    """Each content into its own file (0600) in a new private folder (0700); {NAME: path}."""
    folder = tempfile.mkdtemp(prefix="haptic-tether-")
    _PRIVATE_DIRS.append(folder)
    out = {}
    for k, (name, content) in enumerate(files.items()):
        path = os.path.join(folder, f"file-{k}")
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(content)
        out[name] = path
    return out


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
        print("usage: python -m haptic_coop.peer.process.tether -- COMMAND [ARG ...]", file=sys.stderr)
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
    for folder in _PRIVATE_DIRS:
        shutil.rmtree(folder, ignore_errors=True)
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
