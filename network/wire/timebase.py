"""The time base of every timestamp on the wire (start_ns, send_ns, arrival times) [ns].

The monotonic clock shifted once, at import, onto the Unix epoch: it never jumps
(monotonic), and on hosts whose clocks are NTP-synchronised it agrees across machines to
NTP accuracy, so the orchestrator's start time and a sender's ``send_ns`` mean the same
thing in every process. On one host it is the same for all.
"""

from __future__ import annotations

import time

_OFFSET_NS = time.time_ns() - time.monotonic_ns()
_monotonic_ns = time.monotonic_ns


def now_ns() -> int:
    """Monotonic time on the Unix epoch [ns] (see the module docstring)."""
    return _monotonic_ns() + _OFFSET_NS
