"""Figures of a run, in the style of the paper's Figs 4-7: positions over time, and Δ(t).

Works for any :class:`orchestrator.reference.Trace`; matplotlib's Agg backend, no display needed.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from orchestrator.analysis.metrics import delta  # noqa: E402


def plot_positions(trace, path: str | Path, title: str = "") -> Path:
    """Device (solid) and SVO copy (dashed) positions of every user over time [m vs s]; saves a PNG."""
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(trace.n_users):
        c = colours[i % len(colours)]
        # Users with equal pushes overlap exactly (users 1 and 3 in the paper); thinner lines
        # for later users keep the earlier ones visible underneath.
        lw = max(0.7, 2.4 - 0.5 * i)
        ax.plot(trace.t_s, trace.x_device[:, i], color=c, lw=lw)
        ax.plot(trace.t_s, trace.x_copy[:, i], color=c, lw=0.8 * lw, ls="--")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    _finite_limits(ax, np.concatenate([trace.x_device, trace.x_copy], axis=1))
    # One entry per user (colour) and one per body (line style), not 2N entries.
    handles = [
        Line2D([], [], color="k", lw=1.2, label="device x_HD"),
        Line2D([], [], color="k", lw=1.0, ls="--", label="SVO copy x_O"),
    ]
    handles += [
        Line2D([], [], color=colours[i % len(colours)], lw=2, label=f"user {i + 1}")
        for i in range(min(trace.n_users, 10))
    ]
    if trace.n_users > 10:
        handles.append(Line2D([], [], color="none", label=f"… {trace.n_users} users (colours repeat)"))
    ax.legend(handles=handles, fontsize=7, ncol=2 if len(handles) > 6 else 1, loc="best")
    return _save(fig, path)


def plot_delta(trace, path: str | Path, title: str = "") -> Path:
    """Position coherence Δ(t), eq. (16), on a log axis [m vs s]; saves a PNG."""
    d = delta(trace.x_copy)
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=110)
    positive = np.isfinite(d) & (d > 0)
    ax.semilogy(trace.t_s[positive], d[positive], lw=1.2)
    if np.isfinite(d[-1]):
        ax.axhline(d[-1], color="grey", ls=":", lw=1, label=f"final Δ = {d[-1]:.3g} m")
        ax.legend(fontsize=8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("Δ [m]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def _finite_limits(ax, values: np.ndarray) -> None:
    finite = values[np.isfinite(values)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        pad = 0.05 * (hi - lo or 1.0)
        ax.set_ylim(lo - pad, hi + pad)


def _save(fig, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p)
    plt.close(fig)
    return p
