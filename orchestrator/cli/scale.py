"""`orchestrator scale CONFIG --n 2,3,4,8,16 [--schemes ...] [--distributed] [--out DIR] [--json]`.

For every N and scheme (orchestrator.scaling): the exact minimum SVO mass at the config's
K_T (and per copy, m_O/N) and the exact maximum K_T at the config's mass, from the
eigenvalues. With ``--distributed``, for every row also

* two lockstep runs of N real peer processes at the minimum mass ×(1 ± 2 %), judged by
  orchestrator.stability.diverges on the collected trace (stable above, unstable below
  confirms the boundary), each checked equal to the reference (≤ 1e-12 m), of the
  config's ``duration_s`` (orchestrator.distributed_stability.verdict);

and for every N one realtime run (1/rate_hz on the wall clock, the first scheme given, the
mass raised to 1.5 × that scheme's minimum if the config's is unstable, so the run is
well-behaved) measuring the machine's capacity: deadline-miss rate, lateness p99, CPU per
peer process (psutil, sampled from outside while the run goes, over the span of the peer's
own loop timestamps), messages published and delivered per second.

Outputs (``--out``): scale.json, scale.csv, scale_mass.png (minimum mass and copy mass
against N, and the traditional/averaged ratio) and, with --distributed, realtime.png
(miss rate, lateness p99, CPU per peer against N).
"""

from __future__ import annotations

import csv
import json
import os
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Mapping, Sequence

from orchestrator.analysis import scaling, stability
from orchestrator.cli.common import load_config, print_json
from orchestrator.config import ConfigError
from orchestrator.engine.distributed_stability import DistributedError, verdict

CONFIRM_OFFSET = 0.02  # lockstep confirmations at min mass × (1 ± this)
SAFE_MASS_FACTOR = 1.5  # realtime runs: at least this × the minimum mass
CPU_SAMPLE_S = 0.1
WARMUP_S = 0.5  # realtime runs: the steady miss rate leaves out the loop's first 0.5 s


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


def realtime_config(cfg: Mapping[str, Any], n: int, scheme: str, duration_s: float) -> dict:
    """The capacity run's config: N users, ``scheme``, realtime, mass ≥ 1.5 × min mass if the config's is unstable."""
    c = scaling.config_for(cfg, n, scheme)
    if not stability.is_stable(c):
        m = stability.boundary(c, "svo.mass_kg").value
        if m is None:
            raise ConfigError(f"{scheme}, N={n}: no stable mass for the realtime run")
        c = stability.with_value(c, "svo.mass_kg", SAFE_MASS_FACTOR * m)
    c["clock"] = "realtime"
    c["duration_s"] = float(duration_s)
    return c


def capacity_run(cfg: Mapping[str, Any], n: int, scheme: str, duration_s: float) -> dict[str, Any]:
    """One realtime run of N real peers; the machine's health at 1/rate_hz. Fractions, µs, messages/s."""
    import numpy as np
    import psutil

    from orchestrator.engine.run import execute

    c = realtime_config(cfg, n, scheme, duration_s)
    load_before = os.getloadavg()[0]
    ticks0 = cpu_ticks()
    with CpuSampler() as sampler:
        res = execute(c, join_timeout_s=60.0)
    ticks1 = cpu_ticks()
    steal = None
    if ticks0 and ticks1 and ticks1[1] > ticks0[1]:
        steal = (ticks1[0] - ticks0[0]) / (ticks1[1] - ticks0[1])
    s = res.summary
    peers = s.get("peers") or []
    cpu = []
    period_ns = 1e9 / float(c["rate_hz"])
    warm = int(WARMUP_S * float(c["rate_hz"]))
    steady_misses = steady_steps = 0
    for r in res.results:
        if r is not None and "lateness_ns" in r.arrays and len(r.arrays["lateness_ns"]) > warm + 1:
            late = r.arrays["lateness_ns"][warm + 1 :]
            steady_misses += int((late > period_ns).sum())
            steady_steps += int(late.size)
    for r in res.results:
        if r is None or "t_ns" not in r.arrays or len(r.arrays["t_ns"]) < 3:
            continue
        t_ns = r.arrays["t_ns"]
        f = sampler.cpu_fraction(r.index, float(t_ns[1]) / 1e9, float(t_ns[-1]) / 1e9)
        if f is not None:
            cpu.append(f)
    run_s = float(c["duration_s"])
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
        "deadline_miss_rate_steady": steady_misses / steady_steps if steady_steps else None,
        "steps": sum(p.get("steps") or 0 for p in peers),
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


# ---------------------------------------------------------------- figures


def plot_mass(rows: Sequence[scaling.ScaleRow], path: Path, title: str) -> Path:
    """Minimum total mass m_O and copy mass m_O/N against N (log-log), and the traditional/averaged ratio."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_r) = plt.subplots(1, 2, figsize=(11, 4.3), dpi=110, gridspec_kw={"width_ratios": [3, 2]})
    for scheme, colour in (("traditional", "tab:red"), ("averaged", "tab:blue")):
        pts = [(r.n, r.min_mass_kg, r.min_copy_mass_kg) for r in rows if r.scheme == scheme and r.min_mass_kg]
        if not pts:
            continue
        n, m, mc = zip(*pts, strict=False)
        label = "S_1N traditional" if scheme == "traditional" else "S_2N averaged"
        ax.plot(n, m, "o-", color=colour, label=f"{label}: m_O")
        ax.plot(n, mc, "s--", color=colour, label=f"{label}: copy m_O/N")
    ax.set(xscale="log", yscale="log", xlabel="number of users N", ylabel="minimum stable mass [kg]", title=title)
    ns = sorted({r.n for r in rows})
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ratios = scaling.mass_ratios(rows)
    pts = [(n, v) for n, v in ratios.items() if v]
    if pts:
        ax_r.plot(*zip(*pts, strict=False), "o-", color="k")
        ax_r.plot(ns, [n - 1 for n in ns], ":", color="grey", label="N − 1 (the gain ratio)")
        ax_r.legend(fontsize=8)
    ax_r.set(xlabel="number of users N", ylabel="min mass traditional / averaged", title="ratio")
    ax_r.set_xticks(ns, [str(n) for n in ns])
    ax_r.grid(True, alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _median_per_n(runs: Sequence[dict]) -> list[dict]:
    """Repeated runs of one N folded into one: the median of every numeric field; sorted by N."""
    import numpy as np

    out = []
    for n in sorted({r["n"] for r in runs}):
        rs = [r for r in runs if r["n"] == n]
        folded = dict(rs[0])
        for k, v in rs[0].items():
            vals = [r.get(k) for r in rs]
            if (
                isinstance(v, (int, float))
                and not isinstance(v, bool)
                and all(isinstance(x, (int, float)) for x in vals)
            ):
                folded[k] = float(np.median(vals))
        out.append(folded)
    return out


def plot_realtime(runs: Sequence[dict], path: Path, title: str, labels: Sequence[str] = ()) -> Path:
    """Realtime health against N: deadline-miss rate [%], lateness p99 [ms], CPU per peer [% of a core].

    ``runs`` may hold several measurement series (key "series"); each is one line, repeats
    of one N folded to their median.
    """
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 4), dpi=110)
    total = axes[2].twinx()
    series = sorted({r.get("series", "") for r in runs})
    for name in series:
        rs = _median_per_n([r for r in runs if r.get("series", "") == name and not r.get("error")])
        if not rs:
            continue
        n = [r["n"] for r in rs]
        label = name or None
        (line,) = axes[0].plot(n, [100 * (r["deadline_miss_rate"] or 0) for r in rs], "o-", label=label)
        steady = [
            (r["n"], 100 * r["deadline_miss_rate_steady"]) for r in rs if r.get("deadline_miss_rate_steady") is not None
        ]
        if steady:
            axes[0].plot(
                *zip(*steady, strict=False),
                "x--",
                color=line.get_color(),
                alpha=0.6,
                label=f"{label or 'run'}, after the first {WARMUP_S:g} s",
            )
        axes[1].plot(n, [(r["lateness_us_p99_max"] or 0) / 1000 for r in rs], "o-", label=label)
        (line,) = axes[2].plot(n, [100 * (r["cpu_per_peer"] or 0) for r in rs], "o-", label=label)
        total.plot(n, [r["cpu_peers_total"] or 0 for r in rs], "x--", color=line.get_color(), alpha=0.6)
    cores = next((r.get("cores") for r in runs if r.get("cores")), None)
    if cores:
        total.axhline(cores, color="grey", ls="-.", lw=0.8)
    total.set_ylabel("all peers (dashed) [cores]")
    total.set_ylim(bottom=0)
    axes[0].axhline(1.0, color="grey", ls=":", label="1 % budget")
    axes[0].set_yscale("symlog", linthresh=0.1)
    axes[0].set_ylim(0, 100)
    axes[0].set(xlabel="N peers", ylabel="deadline-miss rate [%]", title="misses")
    axes[1].axhline(1.0, color="grey", ls=":", label="one 1 ms step")
    axes[1].set(xlabel="N peers", ylabel="worst peer's lateness p99 [ms]", title="lateness p99", yscale="log")
    axes[2].set(xlabel="N peers", ylabel="CPU per peer (solid) [% of one core]", title="CPU (psutil)")
    axes[2].set_ylim(bottom=0)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- the command


def analyse(
    cfg: Mapping[str, Any], ns: Sequence[int], schemes: Sequence[str], distributed: bool = False, progress=None
) -> dict[str, Any]:
    """Everything ``scale`` reports, as JSON-able data: rows, ratios, (distributed) confirmations, realtime runs."""
    say = progress or (lambda text: None)
    t0 = time.monotonic()
    rows = scaling.scale_rows(cfg, ns, schemes)
    out: dict[str, Any] = {
        "config": cfg.get("name"),
        "n_values": list(ns),
        "schemes": list(schemes),
        "rows": [r.as_dict() for r in rows],
        "mass_ratio_traditional_over_averaged": {str(k): v for k, v in scaling.mass_ratios(rows).items()},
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
        say(f"  → {_confirm_text(d['distributed'])}")
    out["realtime"] = []
    for n in ns:
        say(f"realtime N={n}: {duration:g} s at {cfg['rate_hz']:g} Hz")
        out["realtime"].append(capacity_run(cfg, n, schemes[0], duration))
        r = out["realtime"][-1]
        say(
            f"  → misses {100 * (r['deadline_miss_rate'] or 0):.2f} %, p99 {r['lateness_us_p99_max']} µs, "
            f"CPU/peer {r['cpu_per_peer']}"
        )
    out["wall_s"] = time.monotonic() - t0
    return out


def _confirm_text(d: dict) -> str:
    if d.get("error"):
        return f"error: {d['error']}"
    a, b = d["above"], d["below"]
    return (
        f"{'confirmed' if d['confirmed'] else 'NOT confirmed'}: +{100 * d['offset']:g} % "
        f"{'stable' if a['stable'] else 'unstable'} ({a['wall_s']:.1f} s), -{100 * d['offset']:g} % "
        f"{'stable' if b['stable'] else 'unstable'} ({b['wall_s']:.1f} s), "
        f"reference error ≤ {d['max_reference_error_m']:g} m"
    )


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def print_tables(result: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    rows = result["rows"]
    r0 = rows[0]
    t = Table(
        title=f"{result['config']}: boundaries against N (eigenvalues; K_T {r0['config_stiffness_n_per_m']:g} N/m, "
        f"m_O {r0['config_mass_kg']:g} kg, {r0['delay_steps']} step delay)"
    )
    cols = ["N", "scheme", "g", "min m_O [kg]", "min m_O/N [kg]", "max K_T [N/m]", "ρ at config"]
    distributed = any("distributed" in r for r in rows)
    if distributed:
        cols += ["lockstep ±2 %", "wall [s]"]
    for c in cols:
        t.add_column(c, justify="right" if c not in ("scheme",) else "left")
    for r in rows:
        k = r["max_stiffness_n_per_m"]
        case = r["stiffness_case"]
        k_text = (
            "none¹"
            if case == "none_stable"
            else f"≥ {k:g} (cap)"
            if case == "stable_to_cap"
            else "0 only"
            if case == "only_zero"
            else _fmt(k, ".6g")
        )
        cells = [
            str(r["n"]),
            r["scheme"],
            f"{r['coordination_gain']:g}",
            _fmt(r["min_mass_kg"], ".6g"),
            _fmt(r["min_copy_mass_kg"], ".6g"),
            k_text,
            f"{r['spectral_radius']:.5f}",
        ]
        if distributed:
            d = r.get("distributed") or {}
            if d.get("error"):
                cells += ["error", "-"]
            else:
                cells += [
                    ("✓ " if d["confirmed"] else "✗ ") + f"{'S' if d['above']['stable'] else 'U'}/"
                    f"{'S' if d['below']['stable'] else 'U'}",
                    f"{d['wall_s']:.1f}",
                ]
        t.add_row(*cells)
    console.print(t)
    if any(r["stiffness_case"] == "none_stable" for r in rows):
        console.print(
            "¹ the config's mass is unstable at every K_T, K_T = 0 included (the coordination damping "
            "g·B_T on the light copy alone destabilises it)"
        )
    ratios = result["mass_ratio_traditional_over_averaged"]
    if any(ratios.values()):
        console.print(
            "min mass traditional / averaged: " + ", ".join(f"N={n}: {_fmt(v, '.3f')}" for n, v in ratios.items())
        )
    if result.get("realtime"):
        t = Table(title="realtime capacity (one run per N)")
        for c in (
            "N",
            "misses [%]",
            "late p99 [µs]",
            "late max [µs]",
            "CPU/peer [%]",
            "peers CPU [cores]",
            "msgs sent/s",
            "delivered/s",
            "load before",
            "error",
        ):
            t.add_column(c, justify="right")
        for r in result["realtime"]:
            t.add_row(
                str(r["n"]),
                _fmt(None if r["deadline_miss_rate"] is None else 100 * r["deadline_miss_rate"], ".2f"),
                _fmt(r["lateness_us_p99_max"], ".0f"),
                _fmt(r["lateness_us_max"], ".0f"),
                _fmt(None if r["cpu_per_peer"] is None else 100 * r["cpu_per_peer"], ".1f"),
                _fmt(r["cpu_peers_total"], ".2f"),
                f"{r['messages_sent_per_s']:.0f}",
                f"{r['messages_delivered_per_s']:.0f}",
                f"{r['load_avg_1min_before']:.1f}",
                r["error"] or "",
            )
        console.print(t)


def write_outputs(out: Path, result: dict) -> list[Path]:
    """scale.json, scale.csv, scale_mass.png and (if measured) realtime.png in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "scale.json", out / "scale.csv"]
    paths[0].write_text(json.dumps(result, indent=2) + "\n")
    fields = [k for k in result["rows"][0] if k != "distributed"]
    with open(paths[1], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(result["rows"])
    rows = [
        scaling.ScaleRow(
            **{k: (tuple(v) if k.endswith("bracket") and v else v) for k, v in r.items() if k != "distributed"}
        )
        for r in result["rows"]
    ]
    paths.append(plot_mass(rows, out / "scale_mass.png", f"{result['config']}: minimum stable SVO mass"))
    if result.get("realtime"):
        paths.append(
            plot_realtime(result["realtime"], out / "realtime.png", f"{result['config']}: real peer processes at 1 kHz")
        )
    return paths


def command(args) -> int:
    ns = scaling.parse_n_values(args.n)
    schemes = scaling.parse_schemes(args.schemes)
    cfg = load_config(args)
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if args.distributed:
        from orchestrator.engine.launch import install_signal_handlers

        install_signal_handlers()
    import sys

    say = None if args.json else (lambda text: print(text, file=sys.stderr, flush=True))
    result = analyse(cfg, ns, schemes, distributed=args.distributed, progress=say)
    if out is not None:
        result["files"] = [str(p) for p in write_outputs(out, result)]
    if args.json:
        print_json(result)
    else:
        print_tables(result)
        if out is not None:
            print(f"written to {out}/")
    failed = any(
        (r.get("distributed") or {}).get("error") or (r.get("distributed") and not r["distributed"]["confirmed"])
        for r in result["rows"]
    )
    return 1 if failed else 0
