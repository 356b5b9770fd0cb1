"""A distributed run's files: summary.json, trace.npz / trace.csv, timing.npz, positions.png, delta.png."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orchestrator.report.jsonable import jsonable
from orchestrator.report.plots import plot_delta, plot_positions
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
        name = res.summary["config"].get("name", "run")
        title = f"{name} ({res.summary['clock']}, {res.summary['n_users']} peer processes)"
        events = (res.summary.get("membership") or {}).get("events")
        written += [
            plot_positions(res.trace, out / "positions.png", title, events),
            plot_delta(res.trace, out / "delta.png", title, events),
        ]
    return written
