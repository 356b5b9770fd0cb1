"""The runs of ``orchestrator scale --distributed``: lockstep confirmations of each exact row
(orchestrator.engine.distributed_stability.verdict at the minimum mass ×(1 ± 2 %)) and one
realtime run per N measuring this machine's capacity (deadline misses, lateness, CPU per
peer process sampled with psutil from outside, messages per second, CPU steal).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import asdict
from typing import Any, Mapping, Sequence

from haptic_coop.orchestrator.analysis import scaling, stability
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.orchestrator.engine.distributed_stability import DistributedError, verdict
from haptic_coop.orchestrator.engine.floor import floor_miss_rate
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between
from haptic_coop.orchestrator.engine.run import execute

CONFIRM_OFFSET = 0.02  # lockstep confirmations at min mass × (1 ± this)
SAFE_MASS_FACTOR = 1.5  # realtime runs: at least this × the minimum mass
CPU_SAMPLE_S = 0.1
WARMUP_S = 0.5  # realtime runs: the steady miss rate leaves out the loop's first 0.5 s
# Capacity: the largest N whose steady miss rate is at most this many times the floor's (N
# bare loops, orchestrator.engine.floor, measured just before the run).
CAPACITY_FACTOR = 2.0

# ---------------------------------------------------------------- lockstep confirmation of one row


def confirm_row(
    cfg: Mapping[str, Any], row: scaling.ScaleRow, duration_s: float, offset: float = CONFIRM_OFFSET, runner=None
) -> dict[str, Any]:
    """Lockstep runs of ``row.n`` real peers at the row's min mass × (1 ± ``offset``).

    Returns {"above": RunVerdict dict, "below": ..., "confirmed": above stable and below
    unstable, "max_reference_error_m", "wall_s"} or {"error": text} if a run failed.
    """
    if row.min_mass_kg is None:
        return {"error": "no minimum mass to confirm"}
    c = scaling.config_for(cfg, row.n, row.scheme)
    try:
        above = verdict(c, "svo.mass_kg", row.min_mass_kg * (1 + offset), duration_s, runner)
        below = verdict(c, "svo.mass_kg", row.min_mass_kg * (1 - offset), duration_s, runner)
    except DistributedError as exc:
        return {"error": str(exc)}
    return {
        "offset": offset,
        "above": asdict(above),
        "below": asdict(below),
        "confirmed": above.stable and not below.stable,
        "max_reference_error_m": max(above.reference_max_error_m or 0.0, below.reference_max_error_m or 0.0),
        "wall_s": above.wall_s + below.wall_s,
    }


# ---------------------------------------------------------------- realtime capacity


class CpuSampler:
    """Samples the cumulative CPU time (user + system) [s] of this process's peer children every ``interval_s``.

    ``samples[index]`` is a list of (Unix time [s], CPU [s]) of the peer launched with
    ``--index index``; :meth:`cpu_fraction` interpolates it over a time span.
    """

    def __init__(self, interval_s: float = CPU_SAMPLE_S):
        import psutil

        self._psutil = psutil
        self.interval_s = interval_s
        self.samples: dict[int, list[tuple[float, float]]] = {}
        self._procs: dict[int, tuple[Any, int | None]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="cpu-sampler", daemon=True)

    def __enter__(self) -> "CpuSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _index(self, proc) -> int | None:
        try:
            argv = proc.cmdline()
        except (self._psutil.NoSuchProcess, self._psutil.AccessDenied, self._psutil.ZombieProcess):
            return None
        if "--run-id" not in argv or "--index" not in argv:
            return None
        try:
            return int(argv[argv.index("--index") + 1])
        except (IndexError, ValueError):
            return None

    def _loop(self) -> None:
        me = self._psutil.Process(os.getpid())
        while not self._stop.is_set():
            try:
                children = me.children(recursive=True)
            except self._psutil.Error:
                children = []
            now = time.time()
            for child in children:
                if child.pid not in self._procs:
                    self._procs[child.pid] = (child, self._index(child))
                proc, index = self._procs[child.pid]
                if index is None:
                    continue
                try:
                    t = proc.cpu_times()
                except self._psutil.Error:
                    continue
                self.samples.setdefault(index, []).append((now, t.user + t.system))
            self._stop.wait(self.interval_s)

    def cpu_fraction(self, index: int, t0: float, t1: float) -> float | None:
        """CPU of peer ``index`` over [t0, t1] (Unix s) as a fraction of one core; None without samples around it."""
        import numpy as np

        s = self.samples.get(index) or []
        if len(s) < 2 or t1 <= t0:
            return None
        ts, cpu = np.array(s).T
        lo, hi = max(t0, ts[0]), min(t1, ts[-1])
        if hi - lo < 2 * self.interval_s:
            return None
        return float((np.interp(hi, ts, cpu) - np.interp(lo, ts, cpu)) / (hi - lo))


def realtime_config(cfg: Mapping[str, Any], n: int, scheme: str, duration_s: float) -> dict:
    """The capacity run's config: N users, ``scheme``, realtime, mass ≥ 1.5 × min mass if the config's is unstable."""
    c = scaling.config_for(cfg, n, scheme)
    changes: dict[str, Any] = {"clock": "realtime", "duration_s": float(duration_s)}
    if not stability.is_stable(c):
        m = stability.boundary(c, "svo.mass_kg").value
        if m is None:
            raise ConfigError(f"{scheme}, N={n}: no stable mass for the realtime run")
        changes["svo.mass_kg"] = SAFE_MASS_FACTOR * m
    return variant(c, changes)


def steady_miss_rate(results, rate_hz: float) -> float | None:
    """Deadline misses (lateness > one period) after the loop's first WARMUP_S, over every peer's steps."""
    period_ns = 1e9 / rate_hz
    warm = int(WARMUP_S * rate_hz)
    misses = steps = 0
    for r in results:
        if r is not None and "lateness_ns" in r.arrays and len(r.arrays["lateness_ns"]) > warm + 1:
            late = r.arrays["lateness_ns"][warm + 1 :]
            misses += int((late > period_ns).sum())
            steps += int(late.size)
    return misses / steps if steps else None


def peer_cpu(results, sampler: CpuSampler) -> list[float]:
    """Each peer's CPU over its own loop's span (its first to last row's t_ns), as a fraction of a core."""
    cpu = []
    for r in results:
        if r is None or "t_ns" not in r.arrays or len(r.arrays["t_ns"]) < 3:
            continue
        t_ns = r.arrays["t_ns"]
        f = sampler.cpu_fraction(r.index, float(t_ns[1]) / 1e9, float(t_ns[-1]) / 1e9)
        if f is not None:
            cpu.append(f)
    return cpu


def capacity_run(cfg: Mapping[str, Any], n: int, scheme: str, duration_s: float) -> dict[str, Any]:
    """One realtime run of N real peers; the machine's health at 1/rate_hz. Fractions, µs, messages/s."""
    import numpy as np
    import psutil

    c = realtime_config(cfg, n, scheme, duration_s)
    run_s, rate = float(c["duration_s"]), float(c["rate_hz"])
    floor = floor_miss_rate(n=n, duration_s=run_s, rate_hz=rate, warmup_s=WARMUP_S)
    load_before = os.getloadavg()[0]
    ticks0 = cpu_ticks()
    with CpuSampler() as sampler:
        res = execute(c, join_timeout_s=60.0)
    ticks1 = cpu_ticks()
    steal = steal_between(ticks0, ticks1)
    s = res.summary
    peers = s.get("peers") or []
    cpu = peer_cpu(res.results, sampler)
    steady = steady_miss_rate(res.results, rate)
    sent = sum(p.get("messages_sent") or 0 for p in peers)
    received = sum(p.get("messages_received") or 0 for p in peers)
    p99 = [p["lateness_us_p99"] for p in peers if p.get("lateness_us_p99") is not None]
    pmax = [p["lateness_us_max"] for p in peers if p.get("lateness_us_max") is not None]
    return {
        "n": n,
        "scheme": scheme,
        "mass_kg": float(c["svo"]["mass_kg"]),
        "duration_s": run_s,
        "rate_hz": float(c["rate_hz"]),
        "error": s.get("error"),
        "deadline_miss_rate": s.get("deadline_miss_rate"),
        "deadline_misses": sum(p.get("deadline_misses") or 0 for p in peers),
        # the same after the first WARMUP_S of the loop (lateness > one period, from the peers' lateness records)
        "deadline_miss_rate_steady": steady,
        "floor_miss_rate": floor,  # N bare loops at the same rate, just before (after their first WARMUP_S)
        "miss_rate_vs_floor": vs_floor(steady, floor, n * max(1, int((run_s - WARMUP_S) * rate))),
        "peer_steps_total": sum(p.get("steps") or 0 for p in peers),  # over every peer (a run's "steps" is per peer)
        "lateness_us_p99_max": max(p99) if p99 else None,
        "lateness_us_p99_median": float(np.median(p99)) if p99 else None,
        "lateness_us_max": max(pmax) if pmax else None,
        "cpu_per_peer": float(np.mean(cpu)) if cpu else None,  # fraction of one core
        "cpu_per_peer_max": float(np.max(cpu)) if cpu else None,
        "cpu_peers_total": float(np.sum(cpu)) if cpu else None,  # cores
        "cores": psutil.cpu_count(),
        "load_avg_1min_before": load_before,  # the machine is shared: other work's load shows here
        "load_avg_1min_after": os.getloadavg()[0],
        "cpu_steal_fraction": steal,  # of all CPU time during the run, taken by the hypervisor
        "messages_sent_per_s": sent / run_s,
        "messages_delivered_per_s": received / run_s,
        "messages_sent_per_wall_s": sent / float(s["wall_s"]) if s.get("wall_s") else None,
        "reference_max_error_m": s.get("reference_max_error_m"),
        "used_step_differences": s.get("used_step_differences"),
        "wall_s": s.get("wall_s"),
    }


def vs_floor(rate: float | None, floor: float | None, ticks: int) -> float | None:
    """``rate`` / ``floor``, both with one miss added over ``ticks`` (so a floor of 0 gives a finite ratio)."""
    if rate is None or floor is None:
        return None
    return (rate + 1.0 / ticks) / (floor + 1.0 / ticks)


def capacity(realtime_rows: Sequence[Mapping[str, Any]]) -> int | None:
    """The largest N whose run held: steady miss rate ≤ CAPACITY_FACTOR × the floor's (None: none held)."""
    held = [r["n"] for r in realtime_rows if (r.get("miss_rate_vs_floor") or float("inf")) <= CAPACITY_FACTOR]
    return max(held) if held else None


# ---------------------------------------------------------------- figures


def analyse(
    cfg: Mapping[str, Any], ns: Sequence[int], schemes: Sequence[str], distributed: bool = False, progress=None
) -> dict[str, Any]:
    """Everything ``scale`` reports, as JSON-able data: rows, ratios, (distributed) confirmations, realtime runs."""
    say = progress or (lambda text: None)
    t0 = time.monotonic()
    rows = scaling.scale_rows(cfg, ns, schemes)
    out: dict[str, Any] = {
        "name": cfg.get("name"),  # the config's name (elsewhere "config" is the resolved config itself)
        "n_values": list(ns),
        "schemes": list(schemes),
        "rows": [r.as_dict() for r in rows],
        scaling.ratio_key(): {str(k): v for k, v in scaling.mass_ratios(rows).items()},
        "eigen_wall_s": time.monotonic() - t0,
    }
    if not distributed:
        return out
    duration = float(cfg["duration_s"])
    for row, d in zip(rows, out["rows"], strict=False):
        say(
            f"lockstep N={row.n} {row.scheme}: min mass {row.min_mass_kg:.6g} kg × (1 ± {CONFIRM_OFFSET:g}), "
            f"{duration:g} s each"
        )
        d["distributed"] = confirm_row(cfg, row, duration)
        say(f"  → {confirm_text(d['distributed'])}")
    out["realtime"] = []
    for n in ns:
        say(f"realtime N={n}: {duration:g} s at {cfg['rate_hz']:g} Hz")
        out["realtime"].append(capacity_run(cfg, n, schemes[0], duration))
        r = out["realtime"][-1]
        say(
            f"  → misses {100 * (r['deadline_miss_rate'] or 0):.2f} % "
            f"(floor {100 * (r['floor_miss_rate'] or 0):.2f} %), "
            f"p99 {r['lateness_us_p99_max'] or 0:.0f} µs, CPU/peer {r['cpu_per_peer'] or 0:.2f} core"
        )
    out["realtime_capacity_n"] = capacity(out["realtime"])
    out["wall_s"] = time.monotonic() - t0
    return out


def confirm_text(d: dict) -> str:
    """One line on a row's lockstep confirmation (progress output)."""
    if d.get("error"):
        return f"error: {d['error']}"
    a, b = d["above"], d["below"]
    return (
        f"{'confirmed' if d['confirmed'] else 'NOT confirmed'}: +{100 * d['offset']:g} % "
        f"{'stable' if a['stable'] else 'unstable'} ({a['wall_s']:.1f} s), -{100 * d['offset']:g} % "
        f"{'stable' if b['stable'] else 'unstable'} ({b['wall_s']:.1f} s), "
        f"reference error ≤ {d['max_reference_error_m']:g} m"
    )
