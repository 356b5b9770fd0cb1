"""What the machine itself did during a run: the hypervisor's CPU steal (/proc/stat)."""

from __future__ import annotations


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs from /proc/stat (Linux); None elsewhere.

    Steal is time the hypervisor gave this VM's virtual CPUs to someone else: on a shared
    host it takes cores away from the peers without showing in the load average.
    """
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def steal_between(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The fraction of all CPU time the hypervisor took between two :func:`cpu_ticks` readings."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])
