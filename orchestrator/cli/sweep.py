"""`orchestrator sweep CONFIG [--delays 1:20] [--vary svo.mass_kg|coordination.stiffness]`: boundaries against delay.

For every one-way delay ``network.delay_ms`` of ``--delays`` and both schemes, the exact
(eigenvalue) boundary along ``--vary`` at the config's N: the minimum stable SVO mass
[kg] at the config's K_T, or the maximum stable K_T [N/m] at the config's mass (with the
cases of orchestrator.scaling.stiffness_limit). A delay of d ms is round(d·rate_hz/1000)
steps (at least 1), as the shim schedules it. Per-link ``network.links`` delays, if any,
are kept (they override the swept default).

Also here: ``orchestrator stability CONFIG --vary network.delay_ms`` (:func:`max_delay_command`),
the largest stable delay of the config, by scanning whole delay steps 1, 2, … (stability
in the delay need not be monotone; the first unstable step ends the scan).
"""

from __future__ import annotations

import copy
import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from orchestrator.analysis import scaling, stability
from orchestrator.cli.common import load_config, print_json
from orchestrator.config import ConfigError, resolved, validate
from peer.model.params import SCHEMES

MAX_DELAY_MS = 1000.0
MAX_DELAY_SCAN_STEPS = 500


def parse_delays(text: str) -> list[float]:
    """``"1:20"`` (1 ms steps, inclusive), ``"1:20:0.5"`` (given step) or ``"1,2,5"`` → sorted unique delays [ms]."""
    text = str(text).strip()
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            a, b, step = (parts + [1.0])[:3]
            if step <= 0 or b < a:
                raise ConfigError(f"--delays: range {text!r} is empty (need start <= end and step > 0)")
            count = int(round((b - a) / step)) + 1
            values = [round(a + i * step, 9) for i in range(count) if a + i * step <= b + 1e-9]
        else:
            values = [float(x) for x in text.split(",") if x.strip()]
    except ConfigError:
        raise
    except ValueError:
        raise ConfigError(
            f"--delays: expected 'a:b', 'a:b:step' or comma-separated milliseconds, got {text!r}"
        ) from None
    if not values:
        raise ConfigError(f"--delays: no delay given, got {text!r}")
    bad = [v for v in values if not 0 <= v <= MAX_DELAY_MS]
    if bad:
        raise ConfigError(f"--delays: every delay must be 0 … {MAX_DELAY_MS:g} ms, got {bad[0]:g}")
    return sorted(set(values))


def with_delay(cfg: Mapping[str, Any], delay_ms: float, scheme: str | None = None) -> dict:
    """A validated, resolved copy of ``cfg`` with network.delay_ms = ``delay_ms`` [ms] (and ``scheme``)."""
    raw = copy.deepcopy(dict(cfg))
    raw["network"] = {**raw["network"], "delay_ms": float(delay_ms)}
    if scheme is not None:
        raw["scheme"] = scheme
    return resolved(validate(raw))


@dataclass(frozen=True)
class SweepRow:
    """One (delay, scheme): the boundary along ``vary`` [kg or N/m]; ``case`` as in orchestrator.scaling."""

    delay_ms: float
    delay_steps: int
    scheme: str
    n: int
    vary: str
    boundary: float | None
    case: str
    note: str


def sweep_rows(
    cfg: Mapping[str, Any], delays_ms: Iterable[float], vary: str = "svo.mass_kg", schemes: Sequence[str] = SCHEMES
) -> list[SweepRow]:
    """The exact boundary along ``vary`` for every delay [ms] × scheme, delay outer."""
    if vary not in stability.VARIABLES:
        raise ConfigError(f"--vary: must be one of {list(stability.VARIABLES)}, got {vary!r}")
    rows = []
    for d in delays_ms:
        for scheme in schemes:
            c = with_delay(cfg, d, scheme)
            steps = int(stability.link_delay_steps(c).max())
            if vary == "coordination.stiffness":
                value, case, _, note = scaling.stiffness_limit(c)
            else:
                b = stability.boundary(c, vary)
                value, note = b.value, b.note
                case = (
                    "bounded" if value is not None else ("stable_to_floor" if stability.is_stable(c) else "none_stable")
                )
            rows.append(SweepRow(float(d), steps, scheme, len(c["users"]), vary, value, case, note))
    return rows


def max_stable_delay_steps(cfg: Mapping[str, Any], max_steps: int = MAX_DELAY_SCAN_STEPS) -> tuple[int | None, int]:
    """(largest stable delay in steps before the first unstable one, or None if 1 step is unstable; steps scanned)."""
    rate = float(cfg["rate_hz"])
    last = None
    for d in range(1, max_steps + 1):
        if not stability.is_stable(with_delay(cfg, d * 1000.0 / rate)):
            return last, d
        last = d
    return last, max_steps


# ---------------------------------------------------------------- output


def _figure(rows: Sequence[SweepRow], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vary = rows[0].vary
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    for scheme, style in (("traditional", "o-"), ("averaged", "s-")):
        pts = [(r.delay_ms, r.boundary) for r in rows if r.scheme == scheme and r.boundary is not None]
        if pts:
            ax.plot(
                *zip(*pts, strict=False),
                style,
                ms=4,
                lw=1.3,
                label=f"{scheme} ({'S_1N' if scheme == 'traditional' else 'S_2N'})",
            )
    ax.set_xlabel("one-way delay T_d [ms]")
    ax.set_ylabel("minimum stable SVO mass m_O [kg]" if vary == "svo.mass_kg" else "maximum stable K_T [N/m]")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _print(rows: Sequence[SweepRow], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    unit = "kg" if rows[0].vary == "svo.mass_kg" else "N/m"
    t = Table(title=title)
    for col in ("delay [ms]", "steps", f"traditional [{unit}]", f"averaged [{unit}]", "trad / avg"):
        t.add_column(col, justify="right")
    by = {(r.delay_ms, r.scheme): r for r in rows}
    for d in sorted({r.delay_ms for r in rows}):
        tr, av = by.get((d, "traditional")), by.get((d, "averaged"))
        cell = lambda r: "-" if r is None else (f"{r.boundary:.6g}" if r.boundary is not None else r.case)  # noqa: E731
        ratio = tr.boundary / av.boundary if tr and av and tr.boundary and av.boundary else None
        steps = (tr or av).delay_steps
        t.add_row(f"{d:g}", str(steps), cell(tr), cell(av), "-" if ratio is None else f"{ratio:.3f}")
    Console().print(t)


def command(args) -> int:
    cfg = load_config(args)
    delays = parse_delays(args.delays)
    start = time.perf_counter()
    rows = sweep_rows(cfg, delays, args.vary)
    wall = time.perf_counter() - start
    title = (
        f"{args.vary} boundary against delay — {len(cfg['users'])} users, "
        f"K_T {cfg['coordination']['stiffness']:g} N/m, m_O {cfg['svo']['mass_kg']:g} kg (eigenvalues)"
    )
    result = {
        "vary": args.vary,
        "n_users": len(cfg["users"]),
        "rate_hz": cfg["rate_hz"],
        "rows": [asdict(r) for r in rows],
        "wall_s": wall,
    }
    if args.out:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.json").write_text(json.dumps(result, indent=2) + "\n")
        with open(out / "sweep.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(asdict(rows[0])))
            w.writeheader()
            w.writerows(asdict(r) for r in rows)
        result["figure"] = str(_figure(rows, out / "sweep.png", title))
    if args.json:
        print_json(result)
    else:
        _print(rows, title)
        if args.out:
            print(f"written to {args.out}/")
    return 0


def max_delay_command(args) -> int:
    """``orchestrator stability CONFIG --vary network.delay_ms``: the largest stable delay, whole steps."""
    if args.method != "eigen":
        raise ConfigError(
            f"--vary network.delay_ms: only --method eigen is supported, got {args.method!r} "
            f"(for the curve against delay see `orchestrator sweep`)"
        )
    cfg = load_config(args)
    start = time.perf_counter()
    last, scanned = max_stable_delay_steps(cfg)
    rate = float(cfg["rate_hz"])
    result = {
        "vary": "network.delay_ms",
        "method": "eigen",
        "boundary": None if last is None else last * 1000.0 / rate,
        "boundary_steps": last,
        "first_unstable_steps": scanned if last is None or last < scanned else None,
        "stable_side": "below",
        "config_value": float(cfg["network"]["delay_ms"]),
        "stable": stability.is_stable(cfg),
        "n_users": len(cfg["users"]),
        "scheme": cfg["scheme"],
        "wall_s": time.perf_counter() - start,
        "note": (
            "unstable already at 1 step"
            if last is None
            else f"stable at every delay up to the scan's end ({scanned} steps)"
            if last == scanned
            else ""
        ),
    }
    if args.json:
        print_json(result)
    else:
        from rich.console import Console

        c = Console()
        b = result["boundary"]
        c.print(
            f"largest stable delay ({cfg['scheme']}, {len(cfg['users'])} users): "
            + ("none" if b is None else f"{b:g} ms ({last} steps)")
            + "; see `orchestrator sweep` for the curve"
        )
        if result["note"]:
            c.print(result["note"])
    return 0
