"""Exit statuses of the ``orchestrator`` command, one place (README, "Exit statuses", lists them).

A peer process has its own (network.wire.control.PeerExit); the orchestrator reports a
peer's status by name in summary.json (``exit_how``).
"""

from __future__ import annotations

from enum import IntEnum


class ExitStatus(IntEnum):
    OK = 0  # every peer finished every planned step
    RUN_FAILED = 1  # the run could not be made: a peer never started or joined, a stall, no trace
    USAGE = 2  # bad input: config, override, option, output path (nothing started)
    PEER_FAILED = 3  # a peer died during the run; the survivors finished; summary.json marks it failed
    DEGRADED = 4  # with --strict: a realtime run whose machine could not keep up (summary.json's health)
    INTERRUPTED = 130  # Ctrl-C / SIGTERM / SIGHUP: peers stopped, what was collected is written
