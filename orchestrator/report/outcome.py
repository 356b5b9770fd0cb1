"""What happened to each peer, in words: one vocabulary for the live view and the run's table.

A row never says ``ok`` for a peer whose run was not: the words come from the peer's last
phase (network.wire.control.PHASES), the run's membership schedule (planned joins and leaves)
and how the run ended (interrupted, stopped where a copy diverged, a peer failed).
"""

from __future__ import annotations

from typing import Any, Mapping

__all__ = ["live_state", "peer_outcome"]


def live_state(status: Mapping[str, Any] | None, *, join: int, leave: int) -> str:
    """A peer's state while the run runs, from its newest status (None: none yet) and its planned
    first update ``join`` and leave ``leave`` (peer.model.membership: the update it no longer runs)."""
    if not status:
        return "no status yet"
    phase, step = status.get("phase"), int(status.get("step") or 0)
    n_steps = int(status.get("n_steps") or 0)
    if phase == "running" and join > 0 and step < join:
        return f"joins at step {join}"
    if phase == "done" and leave <= n_steps:  # a leaver's loop ends at its leave and its rows count as done
        return f"left at step {leave}"
    if phase in ("diverged", "stopped", "failed"):
        return f"{phase} at step {step}"
    return str(phase)


def peer_outcome(
    *,
    phase: str | None,
    step: int,
    started: bool,
    failed: Mapping[str, Any] | None,
    interrupted: bool,
    diverged_run: bool,
    join: int,
    leave: int,
    n_steps: int,
) -> str:
    """What happened to one peer in this run, for summary.json's ``peers[].outcome``.

    ``phase``, ``step``: its last status; ``failed``: its entry in ``failed`` (exit_how, last_step)
    if it failed; ``join``, ``leave``: its planned first update and leave; ``n_steps``: planned."""
    if failed:
        return f"failed at step {failed.get('last_step')}: {failed.get('exit_how')}"
    if not started or phase in (None, "joining", "ready"):
        return "not started" + (" (interrupted before the start)" if interrupted else "")
    if phase == "diverged":
        return f"diverged at step {step}"
    parts = [f"joined at step {join}"] if join > 0 else []
    if phase == "done":
        parts.append(f"left at step {leave}" if leave <= n_steps else "done")
    elif phase == "stopped":
        why = "by the interrupt" if interrupted else "because a copy diverged" if diverged_run else "early"
        parts.append(f"stopped {why} at step {step}")
    else:  # running, failed without being declared so (the run ended around it)
        parts.append(f"{phase} at step {step} when the run ended")
    return ", ".join(parts)
