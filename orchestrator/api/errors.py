"""The API's exceptions: where the command line would exit non-zero, the API raises one of these.

Every run error carries the :class:`~haptic_coop.orchestrator.api.results.Result` (``.result``:
its summary and trace, what was collected) and the command's ``exit_status``:

=====================  ===========  ==========================================================
exception              exit status  when
=====================  ===========  ==========================================================
ConfigError            2            bad input: a config key, a value, an option (nothing ran)
UnstableConfig         2            ``run``: the exact analysis says the config diverges (nothing
                                    ran; ``allow_unstable=True`` runs it anyway)
RunNotMade             1            a peer never started or joined, a stall, no trace
PeerFailed             3            a peer died or stalled during the run; the others finished
DegradedRun            4            ``strict=True`` only: the machine could not keep up
InvalidResult          5            the result differs from the model or cannot be trusted
WriteFailed            6            the files could not be written where asked
Interrupted            130          Ctrl-C (a KeyboardInterrupt): ``.result`` holds what was done
=====================  ===========  ==========================================================
"""

from __future__ import annotations

from typing import Any, ClassVar

from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.exit_status import ExitStatus

__all__ = [
    "ConfigError",
    "DegradedRun",
    "Interrupted",
    "InvalidResult",
    "PeerFailed",
    "RunFailed",
    "RunNotMade",
    "UnstableConfig",
    "WriteFailed",
    "error_for",
]


class UnstableConfig(ConfigError):
    """``run`` refused a config whose loop the exact analysis finds unstable (``.preflight``: the
    verdict, ρ and the nearest boundary, orchestrator.analysis.preflight.Preflight)."""

    def __init__(self, message: str, preflight: Any = None):
        super().__init__(message)
        self.preflight = preflight


class RunFailed(RuntimeError):
    """A run of real peers that the command line would end with a non-zero exit status."""

    exit_status: ClassVar[ExitStatus] = ExitStatus.RUN_FAILED

    def __init__(self, message: str, result: Any = None):
        super().__init__(message)
        self.result = result


class RunNotMade(RunFailed):
    exit_status = ExitStatus.RUN_FAILED


class PeerFailed(RunFailed):
    exit_status = ExitStatus.PEER_FAILED


class DegradedRun(RunFailed):
    exit_status = ExitStatus.DEGRADED


class InvalidResult(RunFailed):
    exit_status = ExitStatus.INVALID_RESULT


class WriteFailed(RunFailed):
    exit_status = ExitStatus.WRITE_FAILED


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) during a run or a sweep; ``result``: what was collected by then."""

    exit_status: ClassVar[ExitStatus] = ExitStatus.INTERRUPTED

    def __init__(self, message: str, result: Any = None):
        super().__init__(message)
        self.result = result


_BY_STATUS: dict[int, type[RunFailed]] = {
    cls.exit_status: cls for cls in (RunNotMade, PeerFailed, DegradedRun, InvalidResult, WriteFailed)
}


def error_for(status: int, message: str, result: Any) -> BaseException | None:
    """The exception for a run's exit ``status`` (None for OK)."""
    if status == ExitStatus.OK:
        return None
    if status == ExitStatus.INTERRUPTED:
        return Interrupted(message, result)
    return _BY_STATUS.get(status, RunFailed)(message, result)
