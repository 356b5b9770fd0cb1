"""Exit statuses of the ``orchestrator`` command, one place (README, "Exit statuses", lists them).

A peer process has its own (network.wire.control.PeerExit); the orchestrator reports a
peer's status by name in summary.json (``exit_how``).

When several apply, the first of INTERRUPTED, RUN_FAILED, PEER_FAILED, INVALID_RESULT
wins; WRITE_FAILED then replaces OK, PEER_FAILED and INVALID_RESULT (the printed summary
and ``verdict`` still say what the run itself gave).
"""

from __future__ import annotations

from enum import IntEnum


class ExitStatus(IntEnum):
    OK = 0  # every peer ran every planned step (or to where the copies diverged) and the result is the model's
    RUN_FAILED = 1  # the run could not be made: a peer never started or joined, a stall, no trace
    USAGE = 2  # bad input: config, override, option, output path, an unstable config for run (nothing started)
    PEER_FAILED = 3  # a peer died or stalled during the run; the survivors finished; summary.json marks it
    DEGRADED = 4  # with --strict: a realtime run whose machine could not keep up (summary.json's health)
    INVALID_RESULT = 5  # the run completed but its result cannot be trusted: verdict.problems names why
    WRITE_FAILED = 6  # the result could not be written (all) where asked: the error line says what was saved where
    INTERRUPTED = 130  # Ctrl-C / SIGTERM / SIGHUP: peers stopped, what was collected is written
