"""Figures of the analyses against N and against delay: minimum mass, realtime capacity, delay sweep."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

from haptic_coop.orchestrator.analysis import scaling
from haptic_coop.orchestrator.analysis.sweep import SweepRow
from haptic_coop.orchestrator.report.plots import fit_title, pyplot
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
    plt = pyplot()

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
    import matplotlib.ticker

    plt = pyplot()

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

    plt = pyplot()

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


# A key's name on an axis, with its unit (the config's own names: configs/README.md)
AXIS_LABELS = {
    "network.delay_ms": "one-way delay T_d [ms]",
    "network.jitter_ms": "jitter [ms]",
    "network.loss": "loss [fraction]",
    "svo.mass_kg": "SVO mass m_O [kg]",
    "svo.damping": "SVO damping b_O [N·s/m]",
    "coordination.stiffness": "coordination stiffness K_T [N/m]",
    "coordination.damping": "coordination damping B_T [N·s/m]",
    "coupling.stiffness": "device coupler stiffness K_VC [N/m]",
    "coupling.damping": "device coupler damping B_VC [N·s/m]",
    "rate_hz": "update rate [Hz]",
    "duration_s": "duration [s]",
}
_SUFFIX_UNITS = {"_ms": "ms", "_kg": "kg", "_hz": "Hz", "_s": "s", "_m": "m", "_n": "N"}
MAX_LEGEND_LINES = 8  # beyond this many lines, colours come from a colour map with its bar, not a legend


def axis_label(key: str) -> str:
    """``key`` on an axis with its unit: a known key's name, else the unit its name ends in."""
    if key in AXIS_LABELS:
        return AXIS_LABELS[key]
    for suffix, unit in _SUFFIX_UNITS.items():
        if key.endswith(suffix):
            return f"{key} [{unit}]"
    return f"{key} [N/m]" if key.endswith("stiffness") else f"{key} [N·s/m]" if key.endswith("damping") else key


def _edges(values: Sequence[float], log: bool):
    """Cell edges around sorted ``values`` (midpoints; geometric on a log axis): a heat map drawn on
    the values' true spacing, 1, 2 and 5 ms as unequal cells."""
    import numpy as np

    v = np.log(values) if log else np.asarray(values, dtype=float)
    if len(v) == 1:
        e = np.array([v[0] - 0.5, v[0] + 0.5]) if not log else np.array([v[0] - 0.35, v[0] + 0.35])
    else:
        mid = (v[1:] + v[:-1]) / 2
        e = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    return np.exp(e) if log else e


def _numeric_first(value) -> tuple:
    """A sort key: numbers by value, then anything else by its text."""
    return (0, value, "") if _is_number(value) else (1, 0, str(value))


def _series_label(key: str, value) -> str:
    return f"{axis_label(key)} = {value:g}" if isinstance(value, (int, float)) else f"{key} = {value}"


def _geometric(values: Sequence[float]) -> bool:
    """Whether sorted ``values`` are spaced more evenly on a log axis than on a linear one (1, 2, 5,
    10, 20 ms: log; 2000, 4000, … 40000 N/m: linear)."""
    import numpy as np

    v = np.asarray(values, dtype=float)
    if len(v) < 3 or v[0] <= 0:
        return False
    lin, log = np.diff(v), np.diff(np.log(v))
    return bool(np.std(log) / np.mean(log) < np.std(lin) / np.mean(lin))


def _value_ticks(ax, axis: str, values: Sequence[float]) -> None:
    """Ticks at the swept values themselves (few of them), written as numbers."""
    import matplotlib.ticker

    if len(values) > 12:
        return
    which = ax.xaxis if axis == "x" else ax.yaxis
    which.set_major_locator(matplotlib.ticker.FixedLocator(list(values)))
    which.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    which.set_minor_locator(matplotlib.ticker.NullLocator())


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def plot_grid(
    rows: Sequence[dict], keys: Sequence[str], metric: str, path: Path, title: str, label: str | None = None
) -> Path:
    """A sweep's ``metric`` over its grid: one key → a line (a line per value of a second key, in
    numeric order; past MAX_LEGEND_LINES coloured by a colour map with its bar); two numeric keys →
    a heat map on the values' true spacing (ρ on a diverging scale centred on 1), unstable points
    crossed out. Later keys: the first value. Every axis names its key's unit."""
    plt = pyplot()

    def numeric(key: str) -> bool:
        return all(_is_number(r[key]) for r in rows)

    if len(keys) >= 2 and not numeric(keys[0]) and numeric(keys[1]):  # the numbers along x, a line per name
        keys = [keys[1], keys[0], *keys[2:]]
    rest = {k: rows[0][k] for k in keys[2:]}
    rows = [r for r in rows if all(r[k] == v for k, v in rest.items())]
    label = label or METRIC_LABELS.get(metric, metric)
    fig, ax = plt.subplots(figsize=(8.5, 4.5), dpi=110)
    if len(keys) >= 2 and numeric(keys[0]) and numeric(keys[1]):
        _heat_map(fig, ax, rows, keys[0], keys[1], metric, label)
    else:
        _lines(fig, ax, rows, keys[0], keys[1] if len(keys) >= 2 else None, metric, label)
    suffix = ", ".join(f"{k} = {v}" for k, v in rest.items())
    fit_title(ax, title + (f"\n({suffix})" if suffix else ""))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _heat_map(fig, ax, rows: Sequence[dict], kx: str, ky: str, metric: str, label: str) -> None:
    """``metric`` over two numeric keys, each cell at its values (plot_grid)."""
    import matplotlib.colors
    import matplotlib.ticker
    import numpy as np

    xs, ys = sorted({r[kx] for r in rows}), sorted({r[ky] for r in rows})
    z = np.full((len(ys), len(xs)), np.nan)
    for r in rows:
        # a diverged point's Δ (10⁹⁰ m) says nothing and would flatten the rest; its ρ does say
        if r.get(metric) is not None and (metric == "spectral_radius" or r.get("stable") is not False):
            z[ys.index(r[ky]), xs.index(r[kx])] = r[metric]
    logx, logy = _geometric(xs), _geometric(ys)
    norm, cmap = None, "viridis"
    finite = z[np.isfinite(z)]
    if metric == "spectral_radius" and finite.size:  # stable below 1, unstable above: a diverging scale
        low, high = min(float(finite.min()), 1.0 - 1e-3), max(float(finite.max()), 1.0 + 1e-3)
        norm, cmap = matplotlib.colors.TwoSlopeNorm(vcenter=1.0, vmin=low, vmax=high), "RdBu_r"
    elif finite.size and finite.min() > 0 and finite.max() > 10 * finite.min():
        norm = matplotlib.colors.LogNorm(vmin=float(finite.min()), vmax=float(finite.max()))
    mesh = ax.pcolormesh(_edges(xs, logx), _edges(ys, logy), z, cmap=cmap, norm=norm)
    diverging = isinstance(norm, matplotlib.colors.TwoSlopeNorm)
    bar_label = "ρ: white at 1, blue stable, red unstable" if diverging else label
    bar = fig.colorbar(mesh, ax=ax, label=textwrap.fill(bar_label, 32))
    if isinstance(norm, matplotlib.colors.TwoSlopeNorm):  # ticks on both halves (each has its own slope)
        bar.set_ticks(sorted({*np.linspace(norm.vmin, 1.0, 4), *np.linspace(1.0, norm.vmax, 4)[1:]}))
        bar.ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:.4g}"))
    bad = [(r[kx], r[ky]) for r in rows if r.get("stable") is False]
    if bad:
        what = "unstable" if metric == "spectral_radius" else "unstable (no colour: it grows without bound)"
        ax.plot(*zip(*bad, strict=True), "x", color="k", ms=7, mew=1.5, label=what)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.0, -0.18), ncol=1, frameon=False)
    ax.set(xscale="log" if logx else "linear", yscale="log" if logy else "linear")
    _value_ticks(ax, "x", xs)
    _value_ticks(ax, "y", ys)
    ax.set(xlabel=axis_label(kx), ylabel=axis_label(ky))


def _lines(fig, ax, rows: Sequence[dict], kx: str, series: str | None, metric: str, label: str) -> None:
    """``metric`` against ``kx``, a line per value of ``series`` (plot_grid)."""
    import matplotlib.colors

    plt = pyplot()
    if series is None:
        values: list = [None]
    elif series == "scheme":
        values = list(dict.fromkeys(r[series] for r in rows))  # the grid's order
    else:
        values = sorted({r[series] for r in rows}, key=_numeric_first)  # 2000 before 10000
    many = series not in (None, "scheme") and len(values) > MAX_LEGEND_LINES and all(map(_is_number, values))
    colours = plt.get_cmap("viridis")
    norm = matplotlib.colors.Normalize(min(values), max(values)) if many else None
    for value in values:
        pts = [(r[kx], r.get(metric)) for r in rows if series is None or r[series] == value]
        pts = [(x, y) for x, y in pts if y is not None]
        # a scheme is drawn as in every other figure (report.styles); many numbers from a colour map
        if series == "scheme":
            style = scheme_style(value)
        elif norm is not None:
            style = {"marker": "o", "color": colours(norm(value))}
        else:
            style = {"marker": "o", "label": None if series is None else _series_label(series, value)}
        if pts:
            ax.plot(*zip(*sorted(pts), strict=True), ls="-", ms=4, **style)
    if norm is not None and series is not None:
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=colours), ax=ax).set_label(axis_label(series))
    ax.set(xlabel=axis_label(kx), ylabel=label)
    if metric == "spectral_radius":
        ax.axhline(1.0, color="grey", ls=":", lw=1, label="ρ = 1 (stability limit)")
    if ax.get_legend_handles_labels()[0]:  # beside the data, never over it
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.grid(True, alpha=0.3)


METRIC_LABELS = {
    "spectral_radius": "spectral radius ρ (translation mode excluded)",
    "delta_final_m": "final position coherence Δ [m]",
    "boundary": "stability boundary",
}
