"""A distributed run's files: summary.json, trace.npz / trace.csv, timing.npz, positions.png, delta.png.

Each file is written whole or not at all (orchestrator.report.atomic), summary.json last,
so that it can say what could not be written. A file that cannot be written where asked (a
full disk, a folder gone) is written into a fallback folder instead, if one is given; the
summary then carries ``write_error`` ({folder, failed: {name: error}, saved, fallback,
rescued}) and the exit status WRITE_FAILED (orchestrator.exit_status: it replaces OK,
PEER_FAILED and INVALID_RESULT).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from haptic_coop.orchestrator.analysis.reference import recorded_devices, simulate
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.orchestrator.report.atomic import write_atomic, write_text_atomic
from haptic_coop.orchestrator.report.compare import clock_of
from haptic_coop.orchestrator.report.jsonable import jsonable
from haptic_coop.orchestrator.report.plots import plot_delta, plot_positions, run_title
from haptic_coop.orchestrator.report.traces import write_csv, write_npz
from haptic_coop.peer.model.profiles import drive

TIMING_FIELDS = ("lateness_ns", "work_ns", "t_ns", "device_seq", "device_t_ns", "f_commanded", "f_applied")
_REPLACED_BY_WRITE_FAILED = {ExitStatus.OK, ExitStatus.PEER_FAILED, ExitStatus.INVALID_RESULT}


@dataclass
class Written:
    """What :func:`write_outputs` did: files saved where asked, those that failed (name → error),
    and those saved in the fallback folder instead."""

    folder: Path
    saved: list[Path] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    fallback: Path | None = None
    rescued: list[Path] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed

    def as_json(self) -> dict:
        return {
            "folder": str(self.folder),
            "failed": dict(self.failed),
            "saved": [p.name for p in self.saved],
            "fallback": str(self.fallback) if self.fallback else None,
            "rescued": [p.name for p in self.rescued],
        }

    def line(self) -> str:
        """One line: what could not be written where, what was saved where."""
        errors = sorted(set(self.failed.values()))
        text = f"could not write {', '.join(self.failed)} in {self.folder} ({'; '.join(errors)})"
        if self.saved:
            text += f"; saved there: {', '.join(p.name for p in self.saved)}"
        if self.rescued:
            text += f"; saved instead in {self.fallback}: {', '.join(p.name for p in self.rescued)}"
        lost = [name for name in self.failed if name not in {p.name for p in self.rescued}]
        if lost:
            text += f"; not saved anywhere: {', '.join(lost)}"
            if "summary.json" in lost:
                text += " (the summary is printed with --json)"
        return text


def _timing(res) -> dict[str, np.ndarray]:
    timing = {}
    for r in res.results:
        if r is not None:
            for name in TIMING_FIELDS:
                if name in r.arrays:
                    timing[f"{name}_{r.index}"] = r.arrays[name]
    return timing


def _writers(res, plots: bool) -> list[tuple[str, Callable[[Path], object]]]:
    """(file name, write(path)) of every file but summary.json, in order."""
    if res.trace is None:
        return []
    trace = res.trace
    out: list[tuple[str, Callable[[Path], object]]] = [
        ("trace.npz", lambda p: write_npz(p, trace)),
        ("trace.csv", lambda p: write_csv(p, trace)),
    ]
    timing = _timing(res)
    if timing:
        out.append(("timing.npz", lambda p: write_atomic(p, lambda f: np.savez_compressed(f, **timing))))
    if plots and trace.n_steps > 0:
        out += run_figures(res)
    return out


def run_figures(res) -> list[tuple[str, Callable[[Path], object]]]:
    """positions.png and delta.png of a run just made (:func:`figures`, from its peers' lateness)."""
    lateness = [r.arrays["lateness_ns"] for r in res.results if r is not None and "lateness_ns" in r.arrays]
    return figures(res.summary, res.trace, lateness)


def saved_lateness(folder: Path) -> list[np.ndarray]:
    """The peers' lateness columns of a saved run (timing.npz), [] without it."""
    try:
        with np.load(Path(folder) / "timing.npz") as z:
            return [z[k] for k in sorted(z.files) if k.startswith("lateness_ns_")]
    except (OSError, ValueError):
        return []


def drops_in(summary: dict) -> dict[tuple[int, int], int]:
    """The unplanned leaves {(viewer, site): first update without it} a summary's events record."""
    events = (summary.get("membership") or {}).get("events") or []
    return {(int(e["by"]), int(e["user"])): int(e["from_step"]) for e in events if e.get("what") == "dropped"}


def partial_note(summary: dict) -> str:
    """What a figure of a run that did not run its plan must say (empty for a whole run)."""
    steps, planned = int(summary.get("steps") or 0), int(summary.get("n_steps_planned") or 0)
    if div := summary.get("diverged"):
        return f"diverged at step {div['step']} ({div['t_s']:g} s): stopped there"
    if summary.get("interrupted"):
        if planned and steps >= planned:
            return "interrupted while collecting: every planned step ran"
        return f"partial: interrupted at step {steps} of {planned}"
    if summary.get("failed_peers"):
        return f"peers {summary['failed_peers']} failed; the survivors ran {steps} of {planned} steps"
    if planned and steps < planned:
        return f"partial: {steps} of {planned} steps"
    return ""


def figures(summary: dict, trace, lateness: Sequence[np.ndarray]) -> list[tuple[str, Callable[[Path], object]]]:
    """positions.png (the model's trajectory beneath the run's, missed deadlines ticked) and delta.png,
    as (file name, write(path)): the one drawing of a run, for ``run`` and for ``plot``."""
    cfg, peers = summary["config"], summary.get("peers")
    title = run_title(cfg, f"{summary['clock']}, {len(peers)} peer processes" if peers else clock_of(summary))
    if note := partial_note(summary):
        title += f"\n{note}"
    events = (summary.get("membership") or {}).get("events")
    reference = None  # a simulate run's trace is the reference itself
    if peers:
        with np.errstate(over="ignore", invalid="ignore"):
            reference = simulate(
                cfg, n_steps=trace.n_steps, drops=drops_in(summary), devices=recorded_devices(cfg, trace)
            )
    period_ns = 1e9 / float(cfg["rate_hz"])
    missed = np.zeros(trace.n_steps + 1, dtype=bool)
    for late in lateness:
        late = late[: trace.n_steps + 1]
        missed[: len(late)] |= late > period_ns
    misses = trace.t_s[missed] if summary.get("clock") == "realtime" else None
    targets = hand_targets(cfg, len(trace.t_s))
    final = summary.get("delta_final_m")
    return [
        ("positions.png", lambda p: plot_positions(trace, p, title, events, reference, misses, targets)),
        ("delta.png", lambda p: plot_delta(trace, p, title, events, final=_final(final))),
    ]


def _final(delta_final_m: float | None) -> tuple[float, str] | None:
    """The summary's final Δ as the figure's, so that the two cannot disagree."""
    return None if delta_final_m is None else (float(delta_final_m), "final Δ (delta_final_m)")


def hand_targets(cfg: dict, rows: int) -> dict[int, np.ndarray]:
    """{user: x_t at steps 0 … rows − 1 [m]} of every user who is a hand (peer.model.profiles)."""
    rate = float(cfg["rate_hz"])
    out = {}
    for i, user in enumerate(cfg["users"]):
        prof, is_hand = drive(user, rate)
        if is_hand:
            out[i] = np.array([prof.value(k) for k in range(rows)])
    return out


def _write_one(w: Written, name: str, write: Callable[[Path], object]) -> None:
    """``name`` into the folder, else into the fallback folder; recorded in ``w``."""
    try:
        w.folder.mkdir(parents=True, exist_ok=True)
        write(w.folder / name)
        w.saved.append(w.folder / name)
        return
    except OSError as exc:
        w.failed[name] = exc.strerror or type(exc).__name__
    if w.fallback is None:
        return
    try:
        w.fallback.mkdir(parents=True, exist_ok=True)
        write(w.fallback / name)
        w.rescued.append(w.fallback / name)
    except OSError:
        pass


def _mark(summary: dict, w: Written) -> None:
    """The write failure into the summary: ``write_error`` and the exit status."""
    summary["write_error"] = w.as_json()
    if summary.get("exit_status") in _REPLACED_BY_WRITE_FAILED:
        summary["exit_status"] = int(ExitStatus.WRITE_FAILED)


def write_outputs(out: Path, res, plots: bool = True, fallback: Path | None = None) -> Written:
    """Write what ``res`` (an orchestrator.engine.run.RunResult) holds into ``out`` (see the
    module docstring); ``res.summary`` is updated when something could not be written."""
    w = Written(Path(out), fallback=Path(fallback) if fallback else None)
    for name, write in _writers(res, plots):
        _write_one(w, name, write)

    def summary_text() -> str:
        if not w.ok:
            _mark(res.summary, w)
        return json.dumps(res.summary, indent=2, default=jsonable) + "\n"

    _write_one(w, "summary.json", lambda p: write_text_atomic(p, summary_text()))
    if not w.ok:
        _mark(res.summary, w)  # summary.json itself may be what failed
        if w.fallback is not None and "summary.json" in w.failed and w.fallback / "summary.json" in w.rescued:
            try:
                write_text_atomic(w.fallback / "summary.json", summary_text())  # now it says so too
            except OSError:
                pass  # the copy written a moment ago stays
    return w
