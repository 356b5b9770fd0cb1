"""Figures of the analyses against N and against delay: minimum mass, realtime capacity, delay sweep."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

from haptic_coop.orchestrator.analysis import scaling
from haptic_coop.orchestrator.analysis.sweep import SweepRow
from haptic_coop.orchestrator.report.styles import scheme_style

WARMUP_S = 0.5  # realtime runs: the steady miss rate leaves out the loop's first 0.5 s (engine.scale)


# What a boundary along each key is, on a figure's axis (stability.VARIABLES).
BOUNDARY_LABELS = {
    "svo.mass_kg": "minimum stable SVO mass m_O [kg]",
    "coordination.stiffness": "maximum stable K_T [N/m]",
    "coupling.stiffness": "maximum stable K_VC [N/m]",
}


def boundary_label(key: str) -> str:
    """The axis label of a boundary along ``key``."""
    return BOUNDARY_LABELS[key]


def plot_sweep(rows: Sequence[SweepRow], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vary = rows[0].vary
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    for scheme in dict.fromkeys(r.scheme for r in rows):
        pts = [(r.delay_ms, r.boundary) for r in rows if r.scheme == scheme and r.boundary is not None]
        if pts:
            ax.plot(*zip(*pts, strict=False), ls="-", ms=4, lw=1.3, **scheme_style(scheme))
    ax.set_xlabel("one-way delay T_d [ms]")
    ax.set_ylabel(boundary_label(vary))
    values = [r.boundary for r in rows if r.boundary]
    if values and max(values) > 10 * min(values):  # a log axis where the boundaries span a decade or more
        ax.set_yscale("log")
    ax.set_title(textwrap.fill(title, 85), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_mass(rows: Sequence[scaling.ScaleRow], path: Path, title: str) -> Path:
    """Minimum total mass m_O and copy mass m_O/N against N (log-log), per scheme, and the paper's
    ratio of its two schemes' masses (orchestrator.analysis.scaling.mass_ratios)."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_r) = plt.subplots(1, 2, figsize=(11, 4.3), dpi=110, gridspec_kw={"width_ratios": [3, 2]})
    for scheme in dict.fromkeys(r.scheme for r in rows):
        pts = [(r.n, r.min_mass_kg, r.min_copy_mass_kg) for r in rows if r.scheme == scheme and r.min_mass_kg]
        if not pts:
            continue
        n, m, mc = zip(*pts, strict=False)
        style = scheme_style(scheme)
        if mc == m:  # a server's one object (centralized): no copies to split it over
            ax.plot(n, m, "o-", color=style["color"], label=f"{style['label']}: m_O, one object")
            continue
        ax.plot(n, m, "o-", color=style["color"], label=f"{style['label']}: m_O")
        ax.plot(n, mc, "s--", color=style["color"], label=f"{style['label']}: copy m_O/N")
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
    numerator, denominator = scaling.RATIO_SCHEMES
    ax_r.set(xlabel="number of users N", ylabel=f"min mass {numerator} / {denominator}", title="ratio")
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


def plot_realtime(runs: Sequence[dict], path: Path, title: str) -> Path:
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


def plot_grid(
    rows: Sequence[dict], keys: Sequence[str], metric: str, path: Path, title: str, label: str | None = None
) -> Path:
    """A sweep's ``metric`` over its grid: one key → a line (a line per value of a second, non-numeric
    key); two numeric keys → a heat map with unstable points crossed out. Later keys: the first value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    def numeric(key: str) -> bool:
        return all(isinstance(r[key], (int, float)) and not isinstance(r[key], bool) for r in rows)

    rest = {k: rows[0][k] for k in keys[2:]}
    rows = [r for r in rows if all(r[k] == v for k, v in rest.items())]
    label = label or METRIC_LABELS.get(metric, metric)
    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=110)
    if len(keys) >= 2 and numeric(keys[0]) and numeric(keys[1]):
        xs, ys = sorted({r[keys[0]] for r in rows}), sorted({r[keys[1]] for r in rows})
        z = np.full((len(ys), len(xs)), np.nan)
        for r in rows:
            if r.get(metric) is not None:
                z[ys.index(r[keys[1]]), xs.index(r[keys[0]])] = r[metric]
        mesh = ax.pcolormesh(range(len(xs)), range(len(ys)), z, shading="nearest", cmap="viridis")
        fig.colorbar(mesh, ax=ax, label=label)
        for r in rows:
            if r.get("stable") is False:
                ax.plot(xs.index(r[keys[0]]), ys.index(r[keys[1]]), "x", color="red", ms=9, mew=2)
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
        ax.set(xlabel=keys[0], ylabel=keys[1])
        if any(r.get("stable") is False for r in rows):
            ax.plot([], [], "x", color="red", label="unstable")
            ax.legend(fontsize=8, loc="upper right")
    else:
        series = keys[1] if len(keys) >= 2 else None
        values = list(dict.fromkeys(r[series] for r in rows)) if series == "scheme" else None  # the grid's order
        for value in values or (sorted({r[series] for r in rows}, key=str) if series else [None]):
            pts = [(r[keys[0]], r.get(metric)) for r in rows if series is None or r[series] == value]
            pts = [(x, y) for x, y in pts if y is not None]
            # a scheme is drawn as in every other figure (report.styles); any other series as matplotlib cycles
            style = (
                scheme_style(value)
                if series == "scheme"
                else {"marker": "o", "label": None if series is None else f"{series} = {value}"}
            )
            if pts:
                ax.plot(*zip(*pts, strict=True), ls="-", ms=4, **style)
        ax.set(xlabel=keys[0], ylabel=label)
        if metric == "spectral_radius":
            ax.axhline(1.0, color="grey", ls=":", lw=1, label="ρ = 1 (stability limit)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    suffix = ", ".join(f"{k} = {v}" for k, v in rest.items())
    ax.set_title(textwrap.fill(title, 85) + (f"\n({suffix})" if suffix else ""), fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


METRIC_LABELS = {
    "spectral_radius": "spectral radius ρ (translation mode excluded)",
    "delta_final_m": "final position coherence Δ [m]",
    "boundary": "stability boundary",
}
