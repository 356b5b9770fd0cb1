"""Saved runs read back: re-drawn figures, and several runs compared (overlaid x(t) and Δ(t), a table).

A run folder is what ``orchestrator run`` or ``orchestrator simulate`` wrote: summary.json
(with the resolved config under "config") and trace.npz.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from haptic_coop.orchestrator.analysis.metrics import delta_live
from haptic_coop.orchestrator.analysis.reference import Trace
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.report.traces import read_npz
from haptic_coop.peer.model.params import human_indices

# The columns of the comparison table: (summary key, header with unit).
COMPARE_COLUMNS = (
    ("positions_final_m", "copy x_O final [m]"),
    ("delta_final_m", "Δ final [m]"),
    ("reference_max_error_m", "max |x_O − reference| [m]"),
    ("replay_max_error_m", "max |x_O − replay| [m]"),
    ("stable", "stable"),
    ("exit_status", "exit status"),
)


@dataclass
class SavedRun:
    """One run folder: its path, summary.json and Trace."""

    path: Path
    summary: dict[str, Any]
    trace: Trace

    @property
    def config(self) -> dict[str, Any]:
        return self.summary["config"]


def read_run(path: str | Path) -> SavedRun:
    """The run saved in ``path``; ConfigError (one line) if it is not a run folder."""
    folder = Path(path)
    summary_path, npz = folder / "summary.json", folder / "trace.npz"
    if not summary_path.is_file() or not npz.is_file():
        raise ConfigError(f"{folder}: not a run folder (needs summary.json and trace.npz)")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
        trace = Trace(**read_npz(npz))
    except (ValueError, TypeError, OSError) as exc:
        raise ConfigError(f"{folder}: cannot read the run ({type(exc).__name__}: {exc})") from None
    if not isinstance(summary.get("config"), dict):
        raise ConfigError(f"{folder}/summary.json: no resolved config under 'config'")
    return SavedRun(folder, summary, trace)


def clock_of(summary: dict[str, Any]) -> str:
    """How a saved run was made: ``realtime`` or ``lockstep`` (real peers), ``reference`` (``simulate``)."""
    return summary.get("clock") or "reference"


def _flat(d: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def labels(runs: Sequence[SavedRun]) -> list[str]:
    """A short label per run from what differs between their configs (e.g. "scheme=traditional"),
    the clock if that differs, else the folder name."""
    flats = [{**_flat(r.config), "clock": clock_of(r.summary)} for r in runs]
    keys = sorted({k for f in flats for k in f} - {"name"})
    differing = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flats}) > 1]
    out = []
    for r, f in zip(runs, flats, strict=True):
        shown = [f"{k}={f.get(k)}" for k in differing if k != "users" and len(json.dumps(f.get(k))) <= 40][:3]
        out.append(", ".join(shown) or r.path.name)
    if len(set(out)) < len(out):  # still ambiguous: the folder names
        out = [f"{r.path.name}: {label}" for r, label in zip(runs, out, strict=True)]
    return out


def compare_rows(runs: Sequence[SavedRun]) -> list[dict[str, Any]]:
    """One row per run: its label, scheme, N, clock, steps and the :data:`COMPARE_COLUMNS` of its summary."""
    rows = []
    for run, label in zip(runs, labels(runs), strict=True):
        s = run.summary
        row = {
            "run": label,
            "path": str(run.path),
            "scheme": run.config.get("scheme"),
            "n_users": len(human_indices(run.config)),
            "clock": clock_of(s),
            "steps": s.get("steps"),
        }
        row.update({key: s.get(key) for key, _ in COMPARE_COLUMNS})
        if "health" in s:
            row["health_verdict"] = (s["health"] or {}).get("verdict")  # ok | degraded (summary.json's health)
        rows.append(row)
    return rows


def plot_compare(runs: Sequence[SavedRun], out: Path) -> list[Path]:
    """compare_positions.png (every run's copies x_O(t), one colour per run, one line style per user, and
    the last quarter zoomed, where Δ lives) and compare_delta.png (Δ(t) of every run)."""
    import numpy as np

    from haptic_coop.orchestrator.report.plots import pyplot, user_style

    plt = pyplot()

    out.mkdir(parents=True, exist_ok=True)
    names = labels(runs)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(11, 4.5), dpi=110, gridspec_kw={"width_ratios": [3, 2]})
    fig_d, ax_d = plt.subplots(figsize=(8.5, 3.8), dpi=110)
    styles = ["-", "--", ":", "-."]
    tails = []
    for k, (run, name) in enumerate(zip(runs, names, strict=True)):
        c, tr = colours[k % len(colours)], run.trace
        tail = slice(int(0.75 * tr.n_steps), None)
        for i in range(tr.n_users):
            # a line style and an offset marker per user: users that coincide still show each
            ls, mark = styles[i % len(styles)], user_style(i, len(tr.t_s))
            ax.plot(tr.t_s, tr.x_copy[:, i], color=c, lw=1.2, ls=ls, label=name if i == 0 else None, **mark)
            zoom_mark = user_style(i, len(tr.t_s[tail]))
            zoom.plot(tr.t_s[tail], tr.x_copy[tail, i], color=c, lw=1.2, ls=ls, **zoom_mark)
        tails.append(tr.x_copy[tail].ravel())
        with np.errstate(invalid="ignore"):
            d = delta_live(tr.x_copy, tr.viewers)  # over the users live at each row
        ok = np.isfinite(d) & (d > 0)
        ax_d.semilogy(tr.t_s[ok], d[ok], color=c, lw=1.2, label=name)
    finite = np.concatenate(tails)
    finite = finite[np.isfinite(finite)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        pad = 0.1 * (hi - lo or abs(hi) or 1e-6)
        zoom.set_ylim(lo - pad, hi + pad)
    for i in range(min(len(styles), max(r.trace.n_users for r in runs))):
        marker = user_style(i, 1)["marker"]
        label = f"user {i}" + (" (styles repeat)" if i == 3 else "")
        ax.plot([], [], color="k", lw=1, ls=styles[i], marker=marker, ms=4, label=label)
    ax.set(xlabel="time [s]", ylabel="SVO copy position x_O [m]", title="copies of every run")
    zoom.set(xlabel="time [s]", ylabel="x_O [m]", title="the last quarter, zoomed")
    ax_d.set(xlabel="time [s]", ylabel="Δ [m]", title="position coherence Δ(t), eq. (16)")
    for a in (ax, zoom, ax_d):
        a.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax_d.legend(fontsize=8)
    paths = [out / "compare_positions.png", out / "compare_delta.png"]
    for f, p in zip((fig, fig_d), paths, strict=True):
        f.tight_layout()
        f.savefig(p)
        plt.close(f)
    return paths
