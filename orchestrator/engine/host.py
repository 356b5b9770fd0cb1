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


# What one realtime peer at 1 kHz takes of a core: a base (its spinning clock, the step, Zenoh's
# threads) and a share per neighbour whose states it receives (docs/scaling.md, "Real-time capacity
# of this machine": 0.23 + 0.046 (N − 1) cores, measured at N = 2 … 4 on this 2-core VM).
PEER_CORES = 0.23
PEER_CORES_PER_NEIGHBOUR = 0.046


def realtime_demand_cores(*, n_here: int, n: int, rate_hz: float) -> float:
    """The cores ``n_here`` of a run's ``n`` realtime peers take on this machine at ``rate_hz`` [Hz]
    (the measured cost, scaled with the rate)."""
    return n_here * (PEER_CORES + PEER_CORES_PER_NEIGHBOUR * max(0, n - 1)) * rate_hz / 1000.0


def capacity_warning(cfg: dict) -> str | None:
    """One line when a realtime run asks this machine for more cores than it has (its local and
    netns peers, by the measured cost per peer), else None. Lockstep runs are exact at any load."""
    import os

    if cfg.get("clock", "realtime") != "realtime":
        return None
    n = len(cfg["users"])
    hosts = cfg.get("hosts") or [None] * n
    here = sum(1 for h in hosts if (h or {}).get("launch", "local") in ("local", "netns"))
    cores = os.cpu_count() or 1
    need = realtime_demand_cores(n_here=here, n=n, rate_hz=float(cfg["rate_hz"]))
    if need <= cores:
        return None
    return (
        f"{here} realtime peers here need about {need:.1f} cores at {float(cfg['rate_hz']):g} Hz and this "
        f"machine has {cores}: most deadlines will be missed (the run is degraded, not wrong); "
        "--clock lockstep gives the exact result at any load"
    )
