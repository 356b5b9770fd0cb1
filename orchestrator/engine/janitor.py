"""What a run leaves on disk if its orchestrator is killed: nothing.

The run's secret (its credentials file) and the local peers' row spool live in the run's
folder while it runs; the orchestrator removes both at its end, but a SIGKILL (or the OOM
killer) gives it no end. A janitor is a tiny process started with the run, in a session of
its own (a signal to the terminal's process group does not reach it), that blocks reading a
pipe whose only writer is the orchestrator. When the orchestrator goes, however it goes, the
kernel closes that end, the read returns, and the janitor removes the paths it was given and
exits. At a normal end the orchestrator removes them itself, closes the pipe and waits for
the janitor (which finds nothing to do): no process outlives the command.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Sequence

__all__ = ["Janitor"]

# Run by the janitor process: wait for EOF on stdin (the orchestrator's end), then remove each path.
_CODE = """\
import os, shutil, sys
sys.stdin.buffer.read()
for p in sys.argv[1:]:
    if os.path.isdir(p) and not os.path.islink(p):
        shutil.rmtree(p, ignore_errors=True)
    else:
        try:
            os.unlink(p)
        except OSError:
            pass
"""


class Janitor:
    """Removes ``paths`` once this process is gone (:meth:`release` ends it at a normal end)."""

    def __init__(self, paths: Sequence[Path]):
        read, self._write = os.pipe()  # not inherited by the peers launched later (PEP 446)
        try:
            self._proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-I", "-c", _CODE, *map(str, paths)],
                stdin=read,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        except OSError:
            self._proc = None  # without a janitor the normal end still removes them
        finally:
            os.close(read)

    def release(self, timeout_s: float = 2.0) -> None:
        """The run ended here (its paths are removed already): let the janitor go and reap it."""
        if self._write >= 0:
            os.close(self._write)
            self._write = -1
        if self._proc is not None:
            try:
                self._proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
            self._proc = None
