"""Scaling with N real peer processes: the heavy runs (not CI).

    .venv/bin/python benchmarks/bench_scale.py scale        [--n 2,3,4,8,16]          # table + lockstep ±2 % confirms
    .venv/bin/python benchmarks/bench_scale.py capacity [--n 2,3,4,6,8,12,16] [--duration 3] --label first [--append]
    .venv/bin/python benchmarks/bench_scale.py distributed                            # N = 3 boundaries, real peers
    .venv/bin/python benchmarks/bench_scale.py sweep                                  # delay 1 … 20 ms, eigen
    .venv/bin/python benchmarks/bench_scale.py figures   # realtime.png from every capacity_*.json

Everything is written to benchmarks/results/ (JSON + PNG). ``scale`` is ``orchestrator scale
configs/scaling.yaml --distributed`` minus its realtime part (lockstep runs of N real peers at
the exact minimum mass × (1 ± 2 %), the config's 2 s each; the 16-peer wall times are the
"16 lockstep peers for 2 s on 2 cores" figure). ``capacity`` is the realtime part alone,
one run per N, at a stable mass; run it at the start and again at the end of a session
(``--label``) since the 2-core machine is shared. ``distributed`` bisects the boundary of
three_users_{avg,trad}.yaml along svo.mass_kg and coordination.stiffness with real peers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from haptic_coop.orchestrator.analysis import scaling, sweep
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.engine import distributed_stability as ds
from haptic_coop.orchestrator.engine import scale as scale_runs
from haptic_coop.orchestrator.engine.launch import install_signal_handlers
from haptic_coop.orchestrator.report import analysis_plots
from haptic_coop.orchestrator.report.analysis_files import write_scale

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
CONFIG = ROOT / "configs" / "scaling.yaml"


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _write(name: str, data) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    p = RESULTS / name
    p.write_text(json.dumps(data, indent=2) + "\n")
    _say(f"wrote {p}")
    return p


def bench_scale(args) -> None:
    cfg = resolved(load(CONFIG, [f"duration_s={args.duration}"]))
    ns = scaling.parse_n_values(args.n)
    t0 = time.monotonic()
    result = scale_runs.analyse(cfg, ns, ["traditional", "averaged"], distributed=False)
    rows = scaling.scale_rows(cfg, ns)
    for row, d in zip(rows, result["rows"], strict=False):
        _say(f"lockstep N={row.n} {row.scheme}: ±2 % of {row.min_mass_kg:.6g} kg, {args.duration:g} s each")
        d["distributed"] = scale_runs.confirm_row(cfg, row, args.duration)
        _say(f"  → {scale_runs.confirm_text(d['distributed'])}")
    result["wall_s"] = time.monotonic() - t0
    result["load_avg_after"] = os.getloadavg()
    _write("scale.json", result)
    write_scale(RESULTS, {**result, "realtime": None})
    (RESULTS / "scale.json").write_text(json.dumps(result, indent=2) + "\n")  # write_outputs rewrote it


def bench_capacity(args) -> None:
    cfg = resolved(load(CONFIG))
    out = []
    for n in scaling.parse_n_values(args.n):
        for rep in range(args.repeats):
            _say(f"realtime N={n} ({args.duration:g} s), load {os.getloadavg()[0]:.1f}")
            r = scale_runs.capacity_run(cfg, n, "averaged", args.duration)
            r.update(series=args.label, repeat=rep, time=time.strftime("%Y-%m-%d %H:%M:%S"))
            _say(
                f"  → misses {100 * (r['deadline_miss_rate'] or 0):.2f} % (after 0.5 s: "
                f"{100 * (r.get('deadline_miss_rate_steady') or 0):.2f} %), p99 {r['lateness_us_p99_max']} µs, "
                f"CPU/peer {r['cpu_per_peer']}, steal {r.get('cpu_steal_fraction')}, "
                f"sent/s {r['messages_sent_per_s']:.0f}, error {r['error']}"
            )
            out.append(r)
    path = RESULTS / f"capacity_{args.label}.json"
    if args.append and path.exists():
        out = sorted(json.loads(path.read_text()) + out, key=lambda r: (r["n"], r.get("time", "")))
    _write(path.name, out)
    bench_figures(args)


def bench_figures(args) -> None:
    runs = []
    for p in sorted(RESULTS.glob("capacity_*.json")):
        runs += json.loads(p.read_text())
    if runs:
        print(capacity_markdown(runs))
        analysis_plots.plot_realtime(
            runs, RESULTS / "realtime.png", "real peer processes at 1 kHz on this 2-core machine"
        )
        _say(f"wrote {RESULTS / 'realtime.png'}")


def capacity_markdown(runs: list[dict]) -> str:
    """The README's table of capacity runs: one line per (series, N), ranges over repeats."""

    def span(values, scale=1.0, spec=".2f"):
        v = [x * scale for x in values if x is not None]
        if not v:
            return "-"
        lo, hi = min(v), max(v)
        return format(lo, spec) if format(lo, spec) == format(hi, spec) else f"{lo:{spec}}–{hi:{spec}}"

    lines = [
        "| series | N | runs | misses [%] | after 0.5 s [%] | lateness p99, worst peer [µs] | CPU per peer [% core] "
        "| all peers [cores] | sent / delivered [msg/s] | load before | steal [%] |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    began = {}
    for r in runs:  # series in the order they were measured
        began[r.get("series", "")] = min(began.get(r.get("series", ""), "~"), r.get("time", ""))
    keys = sorted({(r.get("series", ""), r["n"]) for r in runs}, key=lambda k: (began[k[0]], k[0], k[1]))
    for series, n in keys:
        rs = [r for r in runs if (r.get("series", ""), r["n"]) == (series, n)]
        ok = [r for r in rs if not r.get("error")]
        note = (
            f" ({len(rs) - len(ok)} failed: {rs[0]['error'][:30] if not ok else 'timeout'})"
            if len(ok) < len(rs)
            else ""
        )
        ok = ok or rs
        lines.append(
            f"| {series} | {n} | {len(rs)}{note} | {span([r['deadline_miss_rate'] for r in ok], 100)} "
            f"| {span([r.get('deadline_miss_rate_steady') for r in ok], 100)} "
            f"| {span([r['lateness_us_p99_max'] for r in ok], 1, ',.0f')} "
            f"| {span([r['cpu_per_peer'] for r in ok], 100, '.1f')} | {span([r['cpu_peers_total'] for r in ok])} "
            f"| {ok[0]['messages_sent_per_s']:,.0f} / {span([r['messages_delivered_per_s'] for r in ok], 1, ',.0f')} "
            f"| {span([r['load_avg_1min_before'] for r in ok], 1, '.1f')} "
            f"| {span([r.get('cpu_steal_fraction') for r in ok], 100, '.0f')} |"
        )
    return "\n".join(lines)


def bench_distributed(args) -> None:
    out = []
    for name in ("three_users_avg.yaml", "three_users_trad.yaml"):
        cfg = resolved(load(ROOT / "configs" / name))
        for vary in args.vary.split(","):
            _say(f"{name} along {vary}: bisection over lockstep runs of 3 real peers ({args.duration:g} s each)")
            b = ds.distributed_boundary(cfg, vary, duration_s=args.duration)
            _say(
                f"  → {b.value:.6g} vs eigen {b.eigen_value:.6g} ({100 * b.relative_difference:+.3f} %), "
                f"{len(b.runs)} runs, {b.wall_s:.1f} s"
            )
            out.append({"config": name, **b.as_dict()})
    _write("distributed_n3.json", out)


def bench_sweep(args) -> None:
    cfg = resolved(load(CONFIG))
    rows = sweep.sweep_rows(cfg, sweep.parse_delays("1:20"), "svo.mass_kg")
    data = {"vary": "svo.mass_kg", "n_users": 3, "rows": [r.__dict__ for r in rows]}
    _write("sweep.json", data)
    analysis_plots.plot_sweep(rows, RESULTS / "sweep.png", "minimum stable SVO mass against delay, N = 3 (eigenvalues)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("scale")
    s.add_argument("--n", default="2,3,4,8,16")
    s.add_argument("--duration", type=float, default=2.0)
    s = sub.add_parser("capacity")
    s.add_argument("--n", default="2,3,4,6,8,12,16")
    s.add_argument("--duration", type=float, default=3.0)
    s.add_argument("--repeats", type=int, default=1)
    s.add_argument("--label", default="first")
    s.add_argument("--append", action="store_true", help="add to capacity_<label>.json instead of replacing it")
    s = sub.add_parser("distributed")
    s.add_argument("--vary", default="svo.mass_kg,coordination.stiffness")
    s.add_argument("--duration", type=float, default=1.0)
    sub.add_parser("sweep")
    sub.add_parser("figures")
    args = p.parse_args()
    install_signal_handlers()
    {
        "scale": bench_scale,
        "capacity": bench_capacity,
        "distributed": bench_distributed,
        "sweep": bench_sweep,
        "figures": bench_figures,
    }[args.what](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
