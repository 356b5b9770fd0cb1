"""What the peers of a run return, and their N recorded columns assembled into one Trace."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from haptic_coop.network.wire.control import SITE_COLUMNS, drops_of
from haptic_coop.orchestrator.analysis.reference import Trace, live_rows
from haptic_coop.peer.model.membership import membership
from haptic_coop.peer.model.params import server_indices


@dataclass
class PeerResult:
    """One peer's result: ``stats`` (steps, timing, messages), per-link ``links`` statistics,
    ``rejected`` payloads by reason, and its recorded ``arrays`` (rows 0 … steps)."""

    index: int
    stats: dict[str, Any]
    links: list[dict]
    rejected: dict
    arrays: dict[str, np.ndarray]


def timing_stats(arrays: dict[str, np.ndarray], stats: dict[str, Any]) -> dict[str, float | None]:
    """A peer's loop timing from its rows 1 … steps: lateness p50, p99, max [µs] (0 in lockstep,
    where nothing is late), work per update p50 [µs] (take + step + publish + record), and the
    process's CPU time per update [µs] (all its threads, Zenoh's included)."""
    steps = int(stats.get("steps") or 0)
    late = arrays["lateness_ns"][1 : steps + 1] / 1000.0
    work = arrays["work_ns"][1 : steps + 1] / 1000.0
    cpu = stats.get("cpu_s")
    out: dict[str, float | None] = {"cpu_us_per_step": cpu / steps * 1e6 if cpu is not None and steps else None}
    if late.size == 0:
        return {**out, "lateness_us_p50": None, "lateness_us_p99": None, "lateness_us_max": None, "work_us_p50": None}
    p50, p99 = np.percentile(late, [50, 99])
    out.update(
        lateness_us_p50=float(p50),
        lateness_us_p99=float(p99),
        lateness_us_max=float(late.max()),
        work_us_p50=float(np.median(work)),
    )
    return out


def assemble(
    cfg: dict, results: list[PeerResult | None], failed: set[int] | frozenset[int] = frozenset()
) -> tuple[Trace, int]:
    """The N peers' recorded columns as one Trace, cut to the steps every peer completed.

    ``failed``: peers that died; the trace then runs to the steps every *survivor* completed
    and a failed peer's columns are NaN (used_step -1) after its last collected row.
    ``live``: the membership schedule's rows (peer.model.membership), and only rows collected."""
    n = len(cfg["users"])
    have = [r for r in results if r is not None]
    alive = [r for r in have if r.index not in failed]
    if failed:
        steps = min((int(r.stats["steps"]) for r in alive), default=0) if len(alive) == n - len(failed) else 0
    else:
        steps = min((int(r.stats["steps"]) for r in have), default=0) if len(have) == n else 0
    rows = steps + 1
    cols = {name: np.full((rows, n), np.nan) for name in SITE_COLUMNS}
    used = np.full((rows, n, n), -1, dtype=np.int64)
    collected = np.zeros((rows, n), dtype=bool)
    for r in have:
        a = r.arrays
        m = min(rows, len(a["x_copy"]))
        for name in cols:
            cols[name][:m, r.index] = a[name][:m]
        used[:m, r.index, :] = a["used_step"][:m]
        used[:, r.index, r.index] = -1
        collected[:m, r.index] = True
    t = np.arange(rows) / float(cfg["rate_hz"])
    live = live_rows(membership(cfg, drops_of(r.stats for r in have)), steps) & collected
    return Trace(t_s=t, used_step=used, live=live, servers=server_indices(cfg), **cols), steps
