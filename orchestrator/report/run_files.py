"""A distributed run's files: summary.json, trace.npz / trace.csv, timing.npz, positions.png, delta.png."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orchestrator.analysis.reference import simulate
from orchestrator.report.jsonable import jsonable
from orchestrator.report.plots import plot_delta, plot_positions, run_title
from orchestrator.report.summary import drops_of
from orchestrator.report.traces import write_traces

TIMING_FIELDS = ("lateness_ns", "work_ns", "t_ns")


def write_outputs(out: Path, res, plots: bool = True) -> list[Path]:
    """Write what ``res`` (an orchestrator.engine.run.RunResult) holds into ``out``; returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    p = out / "summary.json"
    p.write_text(json.dumps(res.summary, indent=2, default=jsonable) + "\n")
    written.append(p)
    if res.trace is None:
        return written
    written += write_traces(out, res.trace)
    timing = {}
    for r in res.results:
        if r is not None:
            for name in TIMING_FIELDS:
                if name in r.arrays:
                    timing[f"{name}_{r.index}"] = r.arrays[name]
    if timing:
        np.savez_compressed(out / "timing.npz", **timing)
        written.append(out / "timing.npz")
    if plots and res.trace.n_steps > 0:
        written += run_figures(out, res)
    return written


def run_figures(out: Path, res) -> list[Path]:
    """positions.png (the model's trajectory over the run's, missed deadlines ticked) and delta.png."""
    cfg, s = res.summary["config"], res.summary
    title = run_title(cfg, f"{s['clock']}, {s['n_users']} peer processes")
    events = (s.get("membership") or {}).get("events")
    with np.errstate(over="ignore", invalid="ignore"):
        reference = simulate(cfg, n_steps=res.trace.n_steps, drops=drops_of(r.stats for r in res.results if r))
    period_ns = 1e9 / float(cfg["rate_hz"])
    missed = np.zeros(res.trace.n_steps + 1, dtype=bool)
    for r in res.results:
        if r is not None:
            late = r.arrays["lateness_ns"][: res.trace.n_steps + 1]
            missed[: len(late)] |= late > period_ns
    misses = res.trace.t_s[missed] if s["clock"] == "realtime" else None
    return [
        plot_positions(res.trace, out / "positions.png", title, events, reference, misses),
        plot_delta(res.trace, out / "delta.png", title, events),
    ]
