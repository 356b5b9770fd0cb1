"""Figures of a run, in the style of the paper's Figs 4-7: positions over time, and Δ(t).

Works for any :class:`orchestrator.reference.Trace`; matplotlib's Agg backend, no display needed.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from .metrics import delta  # noqa: E402


def plot_positions(trace, path: str | Path, title: str = "") -> Path:
    """Device (solid) and SVO copy (dashed) positions of every user over time [m vs s]; saves a PNG."""
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(trace.n_users):
        c = colours[i % len(colours)]
        # Users with equal pushes overlap exactly (users 1 and 3 in the paper); thinner lines
        # for later users keep the earlier ones visible underneath.
        lw = max(0.7, 2.4 - 0.5 * i)
        ax.plot(trace.t_s, trace.x_device[:, i], color=c, lw=lw, label=f"x_HD{i + 1} (device {i + 1})")
        ax.plot(trace.t_s, trace.x_copy[:, i], color=c, lw=0.8 * lw, ls="--", label=f"x_O{i + 1} (copy {i + 1})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    _finite_limits(ax, np.concatenate([trace.x_device, trace.x_copy], axis=1))
    ax.legend(fontsize=7, ncol=2 if trace.n_users <= 4 else 4, loc="best")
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
