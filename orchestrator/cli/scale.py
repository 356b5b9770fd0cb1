"""`orchestrator scale CONFIG --n 2,3,4,8,16 [--schemes ...] [--distributed] [--out DIR] [--json]`.

For every N and scheme (orchestrator.scaling): the exact minimum SVO mass at the config's
K_T (and per copy, m_O/N) and the exact maximum K_T at the config's mass, from the
eigenvalues. With ``--distributed``, for every row also

* two lockstep runs of N real peer processes at the minimum mass ×(1 ± 2 %), judged by
  orchestrator.stability.diverges on the collected trace (stable above, unstable below
  confirms the boundary), each checked equal to the reference (≤ 1e-12 m), of the
  config's ``duration_s`` (orchestrator.distributed_stability.verdict);

and for every N one realtime run (1/rate_hz on the wall clock, the first scheme given, the
mass raised to 1.5 × that scheme's minimum if the config's is unstable, so the run is
well-behaved) measuring the machine's capacity: deadline-miss rate, lateness p99, CPU per
peer process (psutil, sampled from outside while the run goes, over the span of the peer's
own loop timestamps), messages published and delivered per second.

Outputs (``--out``): scale.json, scale.csv, scale_mass.png (minimum mass and copy mass
against N, and the traditional/averaged ratio) and, with --distributed, realtime.png
(miss rate, lateness p99, CPU per peer against N).
"""

from __future__ import annotations

import sys

from haptic_coop.orchestrator.analysis import scaling
from haptic_coop.orchestrator.cli.common import console, load_config, output_dir, print_json, print_table, quiet
from haptic_coop.orchestrator.engine.scale import CAPACITY_FACTOR, analyse
from haptic_coop.orchestrator.report.analysis_files import write_scale


def say_line(text: str) -> None:
    """A progress line on stderr (the distributed runs take minutes; each says what it does)."""
    print(text, file=sys.stderr, flush=True)


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _rows_table(result: dict):
    from rich.table import Table

    rows = result["rows"]
    r0 = rows[0]
    t = Table(
        title=f"{result['name']}: boundaries against N (eigenvalues; K_T {r0['config_stiffness_n_per_m']:g} N/m, "
        f"m_O {r0['config_mass_kg']:g} kg, {r0['delay_steps']} step delay)"
    )
    # A scheme whose object is held by the device couplers (centralized) has K_VC where the others have K_T.
    coupled = any(r.get("stiffness_key") == "coupling.stiffness" for r in rows)
    cols = ["N", "scheme", "g", "min m_O [kg]", "min m_O/N [kg]", "max K_T [N/m]" + "²" * coupled, "ρ at config"]
    distributed = any("distributed" in r for r in rows)
    if distributed:
        cols += ["lockstep ±2 %", "wall [s]"]
    for c in cols:
        t.add_column(c, justify="right" if c not in ("scheme",) else "left")
    for r in rows:
        k = r["max_stiffness_n_per_m"]
        case = r["stiffness_case"]
        k_text = (
            "none¹"
            if case == "none_stable"
            else f"≥ {k:g} (cap)"
            if case == "stable_to_cap"
            else "0 only"
            if case == "only_zero"
            else _fmt(k, ".6g")
        ) + ("²" if r.get("stiffness_key") == "coupling.stiffness" else "")
        cells = [
            str(r["n"]),
            r["scheme"],
            f"{r['coordination_gain']:g}",
            _fmt(r["min_mass_kg"], ".6g"),
            _fmt(r["min_copy_mass_kg"], ".6g"),
            k_text,
            f"{r['spectral_radius']:.5f}",
        ]
        if distributed:
            d = r.get("distributed") or {}
            if d.get("error"):
                cells += ["error", "-"]
            else:
                cells += [
                    ("✓ " if d["confirmed"] else "✗ ") + f"{'S' if d['above']['stable'] else 'U'}/"
                    f"{'S' if d['below']['stable'] else 'U'}",
                    f"{d['wall_s']:.1f}",
                ]
        t.add_row(*cells)
    return t


def _realtime_table(result: dict):
    from rich.table import Table

    t = Table(title="realtime capacity (one run per N)")
    for c in (
        "N",
        "misses [%]",
        "floor [%]",
        "× floor",
        "late p99 [µs]",
        "late max [µs]",
        "CPU/peer [%]",
        "peers CPU [cores]",
        "msgs sent/s",
        "delivered/s",
        "load before",
        "error",
    ):
        t.add_column(c, justify="right")
    for r in result["realtime"]:
        t.add_row(
            str(r["n"]),
            _fmt(None if r["deadline_miss_rate"] is None else 100 * r["deadline_miss_rate"], ".2f"),
            _fmt(None if r.get("floor_miss_rate") is None else 100 * r["floor_miss_rate"], ".2f"),
            _fmt(r.get("miss_rate_vs_floor"), ".2f"),
            _fmt(r["lateness_us_p99_max"], ".0f"),
            _fmt(r["lateness_us_max"], ".0f"),
            _fmt(None if r["cpu_per_peer"] is None else 100 * r["cpu_per_peer"], ".1f"),
            _fmt(r["cpu_peers_total"], ".2f"),
            f"{r['messages_sent_per_s']:.0f}",
            f"{r['messages_delivered_per_s']:.0f}",
            f"{r['load_avg_1min_before']:.1f}",
            r["error"] or "",
        )
    return t


def print_tables(result: dict) -> None:
    """The boundaries table (and, if measured, the realtime capacity table)."""
    con = console()
    print_table(_rows_table(result))
    rows = result["rows"]
    if any(r["stiffness_case"] == "none_stable" for r in rows):
        con.print(
            "¹ the config's mass is unstable at every K_T, K_T = 0 included (the coordination damping "
            "g·B_T on the light copy alone destabilises it)"
        )
    if any(r.get("stiffness_key") == "coupling.stiffness" for r in rows):
        con.print(
            "² K_VC, the device coupler (a server's object is held by nothing else; its min m_O is the "
            "object's whole mass)"
        )
    ratios = result[scaling.ratio_key()]
    if any(ratios.values()):
        numerator, denominator = scaling.RATIO_SCHEMES
        con.print(
            f"min mass {numerator} / {denominator}: " + ", ".join(f"N={n}: {_fmt(v, '.3f')}" for n, v in ratios.items())
        )
    if result.get("realtime"):
        print_table(_realtime_table(result))
        con.print(
            f"realtime capacity: N = {_fmt(result.get('realtime_capacity_n'), 'd')} "
            f"(the largest N whose steady miss rate is ≤ {CAPACITY_FACTOR:g}× that of N bare loops "
            "measured just before it)"
        )


def command(args) -> int:
    ns = scaling.parse_n_values(args.n)
    schemes = scaling.parse_schemes(args.schemes)
    cfg = load_config(args)
    out = output_dir(args.out)
    if args.distributed:
        from haptic_coop.orchestrator.engine.launch import install_signal_handlers

        install_signal_handlers()
    result = analyse(cfg, ns, schemes, distributed=args.distributed, progress=None if quiet(args) else say_line)
    if out is not None:
        result["files"] = [str(p) for p in write_scale(out, result)]
    if args.json:
        print_json(result)
    elif not quiet(args):
        print_tables(result)
        if out is not None:
            console().print(f"written to {out}/")
    failed = any(
        (r.get("distributed") or {}).get("error") or (r.get("distributed") and not r["distributed"]["confirmed"])
        for r in result["rows"]
    )
    return 1 if failed else 0
