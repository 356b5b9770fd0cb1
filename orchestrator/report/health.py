"""Could the machine keep up? A run's ``health``: ok or degraded, with the measured reasons.

A realtime run is *degraded* when more than ``max_miss_rate`` of its updates started more
than one period late (a missed deadline), or more than ``max_miss_rate`` of the state
messages arrived after the step the shim made them usable at (so peers used older
neighbour states than the model: the reason a realtime run departs from the reference
while it still equals its own replay). The host's CPU steal during the run is reported
beside them: on a shared VM it is the usual cause. A lockstep run has no deadlines: it is
ok unless the same late-message test fails (it cannot: virtual time waits for everything).
"""

from __future__ import annotations

from typing import Any

DEFAULT_MAX_MISS_RATE = 0.01  # --max-miss-rate: 1 % of the updates, or of the messages
STEAL_WORTH_SAYING = 0.02  # steal above this is named as a likely cause of a degraded run


def health(
    summary: dict[str, Any],
    steal: float | None,
    max_miss_rate: float = DEFAULT_MAX_MISS_RATE,
    load: tuple[float, int] | None = None,
) -> dict:
    """The ``health`` block of summary.json (keys in docs/outputs.md). ``steal``: the hypervisor's
    share of the CPU during the run; ``load``: (1-minute load average at its end, cores)."""
    realtime = summary.get("clock") == "realtime"
    peers = summary.get("peers") or []
    links = summary.get("links") or []
    miss_rate = (summary.get("deadline_miss_rate") or 0.0) if realtime else 0.0
    delivered = sum(int(link.get("delivered") or 0) for link in links)
    late = sum(int(link.get("late_by_transport") or 0) for link in links)
    late_rate = late / delivered if delivered else 0.0
    lateness = [p.get("lateness_us_max") for p in peers if p.get("lateness_us_max") is not None]
    cpu = [p["cpu_us_per_step"] for p in peers if p.get("cpu_us_per_step") is not None]
    reasons = []
    if miss_rate > max_miss_rate:
        reasons.append(f"{miss_rate:.1%} of the updates missed their deadline (more than {max_miss_rate:.1%})")
    if late_rate > max_miss_rate:
        reasons.append(
            f"{late_rate:.1%} of the state messages ({late} of {delivered}) arrived after their step, "
            "so peers used older neighbour states than the model"
        )
    if reasons and steal is not None and steal > STEAL_WORTH_SAYING:
        reasons.append(f"the hypervisor took {steal:.0%} of the CPU during the run (steal)")
    if reasons and load is not None and load[0] > load[1]:
        reasons.append(f"the machine was busy: load average {load[0]:.1f} on {load[1]} cores")
    return {
        "verdict": "degraded" if reasons else "ok",
        "deadline_miss_rate": miss_rate if realtime else None,
        "late_message_rate": late_rate,
        "cpu_steal_fraction": steal,
        "load_average_1min": load[0] if load else None,
        "max_lateness_us": max(lateness) if realtime and lateness else None,
        "cpu_us_per_step_max": max(cpu) if cpu else None,
        "max_miss_rate": max_miss_rate,
        "reasons": reasons,
    }
