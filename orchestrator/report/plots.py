"""Figures of a run, in the style of the paper's Figs 4-7: positions over time, and Δ(t).

Works for any :class:`orchestrator.reference.Trace`; matplotlib's Agg backend, no display needed.
Membership events (summary.json's ``membership.events``) are marked by vertical lines; a user
without a state (not joined yet, left) has NaN there, so its lines begin and end with it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from haptic_coop.orchestrator.analysis.metrics import delta_live, live_mean
from haptic_coop.orchestrator.analysis.stability import stiffness_key
from haptic_coop.orchestrator.report.atomic import write_atomic
from haptic_coop.peer.model.params import device_driver, device_indices, server_indices


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display needed), imported at the first figure: it
    costs ~0.3 s, which a command that draws nothing (--no-plots, --json) does not pay."""
    import matplotlib

    matplotlib.use("Agg")  # before pyplot: the backend is chosen once
    import matplotlib.pyplot as plt

    return plt


_WHAT = {"join": "joins", "leave": "leaves", "dropped": "dropped"}


def event_marks(events) -> list[tuple[float, str]]:
    """(time [s], label) per membership event; one mark per dead peer (its earliest drop)."""
    out: dict[tuple[int, str], tuple[float, str]] = {}
    for e in events or ():
        key = (int(e["user"]), e["what"])
        if key not in out or e["t_s"] < out[key][0]:
            out[key] = (float(e["t_s"]), f"user {e['user']} {_WHAT.get(e['what'], e['what'])}")
    return sorted(out.values())


def _mark(ax, marks) -> None:
    for t, label in marks:
        ax.axvline(t, color="grey", ls=":", lw=1)
        ax.annotate(label, (t, 1.0), xycoords=("data", "axes fraction"), rotation=90, va="top", ha="right", fontsize=7)


def run_title(cfg, what: str) -> str:
    """A figure title with the parameters a reader needs: the config's name, ``what`` (e.g. the
    clock), scheme, N (the users; "+ server" for a scheme's server node), m_O, the stiffness that
    holds the scheme together (K_T, or K_VC for a server's object), the delay, and the users whose
    device is read from a driver rather than simulated."""
    servers = len(server_indices(cfg))
    n = f"{len(cfg['users']) - servers}" + (" + server" if servers else "")
    key = stiffness_key(cfg)
    symbol = "K_VC" if key == "coupling.stiffness" else "K_T"
    section, field = key.split(".")
    return (
        f"{cfg.get('name', 'run')}: {what}, {cfg['scheme']}, N = {n}, "
        f"m_O = {cfg['svo']['mass_kg']:g} kg, {symbol} = {cfg[section][field]:g} N/m, "
        f"T_d = {cfg['network']['delay_ms']:g} ms"
        + "".join(f", user {i}'s device read ({device_driver(cfg['users'][i])})" for i in device_indices(cfg))
    )


def fit_title(ax, title: str, fontsize: float = 10, formula: str = "") -> None:
    """``title`` on ``ax``, each line wrapped at its commas to the figure's width (a title wider
    than its figure is cut at both ends); ``formula`` (mathtext, short when drawn) on a line of its own."""
    fig = ax.get_figure()
    chars = max(30, int(fig.get_figwidth() * 72 / (0.6 * fontsize)))  # ~0.6 em per character
    lines: list[str] = []
    for line in title.split("\n"):
        current = ""
        for part in line.split(", "):  # break between the title's items, never inside one ("T_d = 1 ms")
            joined = f"{current}, {part}" if current else part
            if current and len(joined) > chars:
                lines.append(current + ",")
                current = part
            else:
                current = joined
        lines.append(current)
    ax.set_title("\n".join(lines + ([formula] if formula else [])), fontsize=fontsize)


# Δ's definition, eq. (16), written on its axis
DELTA_DEFINITION = r"$\Delta = \sqrt{\frac{1}{N}\sum_{i}\,(x_{O,i} - \bar{x}_O)^2}$  (eq. 16, over the live copies)"

MARKERS = "os^vD<>p*h"  # one per user: lines of users with equal parameters coincide, the markers do not


def user_style(i: int, n_rows: int) -> dict:
    """User i's markers, spread over the run and offset from the other users' (so coinciding lines show both)."""
    every = max(1, n_rows // 12)
    return {"marker": MARKERS[i % len(MARKERS)], "markevery": (i * every // max(1, len(MARKERS)), every), "ms": 4}


def plot_positions(
    trace, path: str | Path, title: str = "", events=(), reference=None, misses=None, targets=None
) -> Path:
    """Device (solid) and SVO copy (dashed) positions of every user over time [m vs s]; saves a PNG.

    Users are told apart by colour and by markers (offset per user, so users with equal
    parameters, whose lines coincide, still show each). Below, each copy relative to the
    mean of the live copies [mm]: the steady state where Δ lives, invisible on the full
    scale. ``reference``: a Trace of the model (the reference simulation) drawn thin and
    black in both panels; ``misses``: times [s] of missed deadlines, ticked in red.
    ``events``: summary.json's ``membership.events``, marked by vertical lines. When a
    user's force changes over time (a profile, a hand), a panel shows every F_h [N]. ``targets``:
    {user: x_t(t) [m], shape (rows,)} of the hands, drawn dash-dotted in the user's colour."""
    marks = event_marks(events)
    # F_h of the updates each user made (a user's first row, its initial state, has no force)
    f_h = np.where(trace.live[1:] & trace.live[:-1], trace.f_human[1:], np.nan)
    varying = bool(np.any(np.nanmax(f_h, axis=0, initial=-np.inf) > np.nanmin(f_h, axis=0, initial=np.inf)))
    extra = ["force"] if varying else []
    extra.append("relative")
    plt = pyplot()
    fig, axes = plt.subplots(
        1 + len(extra),
        1,
        figsize=(8.5, 4.5 + 2.4 * len(extra)),
        dpi=110,
        sharex=True,
        height_ratios=(3, *[2] * len(extra)),
        squeeze=False,
    )
    ax, panels = axes[0, 0], dict(zip(extra, axes[1:, 0], strict=True))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    rows = len(trace.t_s)
    servers = set(trace.servers.tolist())
    for i in range(trace.n_users):
        if i in servers:  # the one object (its device columns repeat it); the users' dashed lines: their views
            ax.plot(trace.t_s, trace.x_copy[:, i], color="k", lw=1.6, alpha=0.7)
            continue
        c, style = colours[i % len(colours)], user_style(i, rows)
        ax.plot(trace.t_s, trace.x_device[:, i], color=c, lw=1.4, **style)
        ax.plot(trace.t_s, trace.x_copy[:, i], color=c, lw=1.1, ls="--", **{**style, "mfc": "none"})
    if reference is not None:  # beneath the copies: where the run is the model, the model's line is hidden
        ax.plot(reference.t_s, reference.x_copy, color="k", lw=0.8, ls=":", zorder=1.5)
    for i, x_t in (targets or {}).items():
        ax.plot(trace.t_s, x_t[: len(trace.t_s)], color=colours[i % len(colours)], lw=0.9, ls="-.", alpha=0.8)
    ax.set_ylabel("position [m]")
    fit_title(ax, title)
    ax.grid(True, alpha=0.3)
    _finite_limits(ax, np.concatenate([trace.x_device, trace.x_copy], axis=1))
    _mark(ax, marks)
    _misses(ax, misses)
    if "force" in panels:
        _forces(panels["force"], trace, colours, marks, last=False)
    _relative(panels["relative"], trace, colours, marks, reference, misses)
    handles = _legend(
        trace.n_users - len(servers), colours, reference is not None, misses, bool(servers), bool(targets)
    )
    ax.legend(handles=handles, fontsize=7, ncol=2, loc="best")
    return _save(fig, path)


def _legend(n_users: int, colours, reference: bool, misses, server: bool = False, targets: bool = False) -> list:
    """One entry per user (colour and marker), one per body (line style), the overlays; not 2N entries.
    ``server``: the copies are the users' views of a server's object, drawn too."""
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], color="k", lw=1.2, label="device x_HD"),
        Line2D([], [], color="k", lw=1.0, ls="--", label="user's view of x_O" if server else "SVO copy x_O"),
    ]
    if server:
        handles.append(Line2D([], [], color="k", lw=1.6, alpha=0.7, label="server's SVO x_O"))
    handles += [
        Line2D([], [], color=colours[i % len(colours)], lw=2, marker=MARKERS[i % len(MARKERS)], label=f"user {i}")
        for i in range(min(n_users, 10))
    ]
    if n_users > 10:
        handles.append(Line2D([], [], color="none", label=f"… {n_users} users (colours repeat)"))
    if targets:
        handles.append(Line2D([], [], color="k", lw=0.9, ls="-.", label="hand target x_t"))
    if reference:
        handles.append(Line2D([], [], color="k", lw=0.8, ls=":", label="reference model, x_O (beneath)"))
    if misses is not None and len(misses):
        handles.append(Line2D([], [], color="red", lw=0, marker="|", ms=8, label=f"missed deadlines ({len(misses)})"))
    return handles


def _misses(ax, misses) -> None:
    """A red tick at the bottom of the axis for every missed deadline (time [s])."""
    if misses is not None and len(misses):
        ax.plot(misses, np.zeros(len(misses)), "|", color="red", ms=8, transform=ax.get_xaxis_transform(), alpha=0.6)


def _forces(ax, trace, colours, marks, last: bool) -> None:
    """Each user's force on its device, F_h [N] (a profile, or a hand's spring-damper force)."""
    for i in range(trace.n_users):
        ax.plot(trace.t_s[1:], trace.f_human[1:, i], color=colours[i % len(colours)], lw=max(0.7, 2.0 - 0.4 * i))
    if last:
        ax.set_xlabel("time [s]")
    ax.set_ylabel("F_h [N]")
    ax.grid(True, alpha=0.3)
    _finite_limits(ax, trace.f_human[len(trace.f_human) // 10 :])
    _clipped_note(ax, trace.t_s[1:], trace.f_human[1:], "N")
    for t, _ in marks:
        ax.axvline(t, color="grey", ls=":", lw=1)


def _offsets(trace) -> np.ndarray:
    """Each live copy minus the mean of the live copies at that row [mm]; NaN where a user has no
    state, and in a server's column (its object is not one of the users' copies: Δ's columns)."""
    live, x = trace.viewers, trace.x_copy
    mean, equal = live_mean(x, live)  # equal copies (a server's views): 0 apart exactly, as Δ
    return np.where(live, np.where(equal[:, None], 0.0, x - mean[:, None]), np.nan) * 1000.0


def _relative(ax, trace, colours, marks, reference=None, misses=None) -> None:
    """Each live copy minus the mean of the live copies at that row [mm] (where Δ lives)."""
    offset = _offsets(trace)
    rows = len(trace.t_s)
    for i in range(trace.n_users):
        ax.plot(trace.t_s, offset[:, i], color=colours[i % len(colours)], lw=1.2, **user_style(i, rows))
    if reference is not None:
        ax.plot(reference.t_s, _offsets(reference), color="k", lw=0.8, ls=":", zorder=1.5)
    _misses(ax, misses)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("x_O − live mean [mm]")
    ax.grid(True, alpha=0.3)
    # the start-up transient is large; the scale follows the rest, and says what it leaves out
    settled = offset[len(offset) // 10 :]
    _finite_limits(ax, settled if np.isfinite(settled).any() else offset)
    _clipped_note(ax, trace.t_s, offset, "mm")
    for t, _ in marks:
        ax.axvline(t, color="grey", ls=":", lw=1)


def _clipped_note(ax, t: np.ndarray, values: np.ndarray, unit: str) -> None:
    """Say on the axis what its limits leave out (the start-up transient): when and how far."""
    lo, hi = ax.get_ylim()
    with np.errstate(invalid="ignore"):
        out = np.isfinite(values) & ((values < lo) | (values > hi))
    if not out.any():
        return
    rows = np.flatnonzero(out.any(axis=1) if out.ndim > 1 else out)
    v = values[out]
    ax.text(
        0.99,
        0.03,
        f"off scale until {t[rows[-1]]:.3g} s: {v.min():.3g} … {v.max():.3g} {unit}",
        transform=ax.transAxes,
        ha="right",
        va="bottom",
        fontsize=7,
        color="dimgrey",
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8},
    )


def plot_delta(trace, path: str | Path, title: str = "", events=(), final: tuple[float, str] | None = None) -> Path:
    """Position coherence Δ(t), eq. (16) over the live copies, on a log axis [m vs s] (a linear one if
    Δ is 0 throughout); saves a PNG. ``final``: (Δ [m], its label) drawn as the final value, as the
    tables take it (default: the last row's Δ, the summary's ``delta_final_m``)."""
    d = delta_live(trace.x_copy, trace.viewers)
    fig, ax = pyplot().subplots(figsize=(8, 3.5), dpi=110)
    positive = np.isfinite(d) & (d > 0)
    if positive.any():
        ax.semilogy(trace.t_s[positive], d[positive], lw=1.2)
    else:  # Δ = 0 wherever defined (one object, seen alike by all): nothing a log axis can show
        finite = np.isfinite(d)
        ax.plot(trace.t_s[finite], d[finite], lw=1.2, label="Δ = 0 at every step")
    value, label = final if final is not None else (float(d[-1]), "final Δ (the last step's)")
    if np.isfinite(value) and value > 0:
        ax.axhline(value, color="grey", ls=":", lw=1, label=f"{label} = {value:.3g} m")
    elif np.isfinite(value):
        ax.plot([], [], " ", label=f"{label} = 0 m")
    if np.isfinite(value):
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("Δ [m], eq. (16)")
    fit_title(ax, title, formula=DELTA_DEFINITION)
    ax.grid(True, which="both", alpha=0.3)
    _mark(ax, event_marks(events))
    return _save(fig, path)


def _finite_limits(ax, values: np.ndarray) -> None:
    finite = values[np.isfinite(values)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        pad = 0.05 * (hi - lo or 1.0)
        ax.set_ylim(lo - pad, hi + pad)


def _save(fig, path: str | Path) -> Path:
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        write_atomic(p, lambda f: fig.savefig(f, format="png"))
    finally:
        pyplot().close(fig)
    return p
