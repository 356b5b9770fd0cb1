"""What mutual TLS costs against user/password authentication, on a loopback-only run.

    python benchmarks/bench_security.py [--n 3] [--pairs 5] [--lockstep-s 10] [--realtime-s 5] [--json FILE]
    python benchmarks/bench_security.py --pairs 5 --json benchmarks/results/security.json

The project's run (``orchestrator.engine.run.execute`` of configs/scaling.yaml with N users,
every peer on this machine) with ``security.mode: usrpwd`` (A: one user/password pair per run,
network.auth) and with ``security.mode: tls`` (B: a per-run certificate authority, one
certificate per process, mutual TLS on ``tls/`` endpoints and Zenoh's access control,
network.identity and network.access). A and B alternate run by run, A B A B … (``--pairs``
pairs), in two cases, and every pair's ratio B/A is reported with the median and the range
of the ratios: on a shared VM absolute figures drift, ratios measured in the same minutes
do not.

* lockstep (``clock=lockstep``, ``duration_s=--lockstep-s``): speed = the median over the
  peers of each peer's own steps / wall_s (the span of its loop, as the peer measured it).
* realtime (``clock=realtime``, ``duration_s=--realtime-s``, 1 kHz): CPU per step = the
  median over the peers of summary ``peers[i].cpu_us_per_step`` (the peer process's CPU time,
  all threads, Zenoh's included, over its loop, divided by its steps), and the run's deadline
  miss rate (summary ``deadline_miss_rate``: misses over steps of all peers).
* setup, in both cases: the wall time of the ``execute()`` call, from call to return
  (certificates or credentials written, peers launched, sessions opened and joined, the run,
  the collection and the verdict); and ``setup_s`` = that minus the slowest peer's loop wall_s,
  i.e. everything but the stepping (in lockstep the loop's length depends on the speed, so
  ``setup_s`` is the figure that isolates session setup there).

For every run the host's CPU steal during it is recorded (/proc/stat ``cpu`` line: steal is
its 8th value; fraction = Δsteal / Δtotal of the first 8 values,
orchestrator.engine.host.cpu_ticks). Every run must end with exit_status 0.

Measurable: a quantity's median B/A ratio lies outside the spread of its A values between
pairs (each A over the median of the A values, min–max): a difference smaller than how far
usrpwd runs differ from each other in the same minutes cannot be told from the drift.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "scaling.yaml"
A_MODE, B_MODE = "usrpwd", "tls"


def bench_config(n: int, clock: str, duration_s: float, mode: str) -> dict:
    """configs/scaling.yaml with N users, the clock, duration and security mode, resolved; its SVO
    mass raised where N makes it unstable (as benchmarks/bench_baseline.py does)."""
    from haptic_coop.orchestrator.analysis import stability
    from haptic_coop.orchestrator.config import load, resolved
    from haptic_coop.orchestrator.config.variant import variant
    from haptic_coop.orchestrator.engine.scale import SAFE_MASS_FACTOR

    cfg = resolved(
        load(CONFIG, [f"users={{count: {n}}}", f"clock={clock}", f"duration_s={duration_s}", f"security.mode={mode}"])
    )
    if not stability.is_stable(cfg):
        cfg = variant(cfg, {"svo.mass_kg": SAFE_MASS_FACTOR * stability.boundary(cfg, "svo.mass_kg").value})
    return cfg


class RunFailed(RuntimeError):
    pass


def one_run(n: int, clock: str, duration_s: float, mode: str) -> dict[str, Any]:
    """One run: its per-peer figures, the execute() wall time, and the steal during it."""
    from haptic_coop.orchestrator.engine.run import execute

    cfg = bench_config(n, clock, duration_s, mode)
    ticks0 = cpu_ticks()
    t0 = time.perf_counter()
    res = execute(cfg, join_timeout_s=120)
    execute_s = time.perf_counter() - t0
    ticks1 = cpu_ticks()
    s = res.summary
    if s.get("exit_status") != 0:
        print(f"run failed ({mode}, {clock}): exit_status {s.get('exit_status')}: {s.get('error')}", flush=True)
        raise RunFailed(f"{mode} {clock}: exit_status {s.get('exit_status')}: {s.get('error')}")
    assert s["exit_status"] == 0, s.get("error")
    peers = s["peers"]
    speeds = [p["steps"] / p["wall_s"] for p in peers if p.get("steps") and p.get("wall_s")]
    cpu = [p["cpu_us_per_step"] for p in peers if p.get("cpu_us_per_step") is not None]
    loop_wall = max(p["wall_s"] for p in peers if p.get("wall_s") is not None)
    return {
        "mode": mode,
        "clock": clock,
        "duration_s": duration_s,
        "run_id": s.get("run_id"),
        "exit_status": s["exit_status"],
        "steps_per_s": statistics.median(speeds),
        "cpu_us_per_step": statistics.median(cpu) if cpu else None,
        "miss_rate": s.get("deadline_miss_rate"),
        "execute_s": execute_s,
        "setup_s": execute_s - loop_wall,
        "summary_wall_s": s.get("wall_s"),
        "steal": steal_between(ticks0, ticks1),
        "load_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "health": s.get("health"),
        "peers": [
            {
                k: p.get(k)
                for k in (
                    "index",
                    "steps",
                    "wall_s",
                    "cpu_us_per_step",
                    "deadline_misses",
                    "lateness_us_p99",
                    "work_us_p50",
                )
            }
            for p in peers
        ],
    }


# ---------------------------------------------------------------- statistics


# What each case's tables show: (the row's key, the table's title, its numbers' format).
QUANTITIES: dict[str, tuple[tuple[str, str, str], ...]] = {
    "lockstep": (
        ("steps_per_s", "lockstep speed [steps/s], {seconds:g} s runs", ".1f"),
        ("execute_s", "lockstep execute() wall [s]", ".3f"),
        ("setup_s", "lockstep setup = execute() − loop wall [s]", ".3f"),
    ),
    "realtime": (
        ("cpu_us_per_step", "realtime CPU per step [µs], {seconds:g} s runs", ".1f"),
        ("execute_s", "realtime execute() wall [s]", ".3f"),
        ("setup_s", "realtime setup = execute() − loop wall [s]", ".3f"),
    ),
}


def ratio(a: float | None, b: float | None) -> float | None:
    return b / a if a is not None and b is not None and a != 0 else None


def spread(values: list[float]) -> list[float] | None:
    """Each value over their median, min–max: how far runs of one kind differ between pairs."""
    vals = [v for v in values if v is not None]
    if not vals:
        return None
    med = statistics.median(vals)
    if med == 0:
        return None
    return [min(vals) / med, max(vals) / med]


def quantity_stats(rows: list[dict], key: str) -> dict[str, Any]:
    """Per pair A, B, B/A; the median ratio, its range, the A and B spreads, and the verdict."""
    a = [r["A"][key] for r in rows]
    b = [r["B"][key] for r in rows]
    ratios = [ratio(x, y) for x, y in zip(a, b, strict=True)]
    valid = [x for x in ratios if x is not None]
    out: dict[str, Any] = {
        "A": a,
        "B": b,
        "ratios": ratios,
        "median_A": statistics.median([x for x in a if x is not None]) if any(x is not None for x in a) else None,
        "median_B": statistics.median([x for x in b if x is not None]) if any(x is not None for x in b) else None,
        "median_ratio": statistics.median(valid) if valid else None,
        "ratio_range": [min(valid), max(valid)] if valid else None,
        "A_spread": spread(a),
        "B_spread": spread(b),
    }
    sp, med = out["A_spread"], out["median_ratio"]
    out["measurable"] = None if sp is None or med is None else not (sp[0] <= med <= sp[1])
    return out


def alternate(
    pairs: int, a: Callable[[], dict], b: Callable[[], dict], keep: Callable[[list[dict]], None]
) -> list[dict]:
    """A B A B …: the two runs of every pair (``keep`` is told the rows so far after each pair)."""
    rows: list[dict] = []
    for i in range(pairs):
        ra = a()
        rb = b()
        rows.append({"pair": i, "A": ra, "B": rb})
        keep(rows)
    return rows


# ---------------------------------------------------------------- output


def fmt(v: float | None, spec: str) -> str:
    return "—" if v is None else format(v, spec)


def pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.2f}%"


def print_table(title: str, rows: list[dict], key: str, spec: str, stats: dict[str, Any]) -> None:
    print(f"\n{title}   (A = {A_MODE}, B = {B_MODE})")
    print(f"  {'pair':>4}  {'A':>12}  {'B':>12}  {'B/A':>7}  {'steal A':>8}  {'steal B':>8}")
    for r, q in zip(rows, stats["ratios"], strict=True):
        print(
            f"  {r['pair']:>4}  {fmt(r['A'][key], spec):>12}  {fmt(r['B'][key], spec):>12}  {fmt(q, '.3f'):>7}"
            f"  {pct(r['A']['steal']):>8}  {pct(r['B']['steal']):>8}"
        )
    rng, sa, sb = stats["ratio_range"], stats["A_spread"], stats["B_spread"]
    print(
        f"  median B/A {fmt(stats['median_ratio'], '.3f')}"
        f"  [{fmt(rng[0] if rng else None, '.3f')}–{fmt(rng[1] if rng else None, '.3f')}]"
        f"   A spread (A/median A) [{fmt(sa[0] if sa else None, '.3f')}–{fmt(sa[1] if sa else None, '.3f')}]"
        f"   B spread [{fmt(sb[0] if sb else None, '.3f')}–{fmt(sb[1] if sb else None, '.3f')}]"
        f"   measurable: {stats['measurable']}"
    )


def miss_rates(rows: list[dict]) -> dict[str, Any]:
    a = [r["A"]["miss_rate"] or 0.0 for r in rows]
    b = [r["B"]["miss_rate"] or 0.0 for r in rows]
    return {
        "A": a,
        "B": b,
        "median_A": statistics.median(a),
        "median_B": statistics.median(b),
        "range_A": [min(a), max(a)],
        "range_B": [min(b), max(b)],
        "differences": [y - x for x, y in zip(a, b, strict=True)],
        "median_difference": statistics.median(y - x for x, y in zip(a, b, strict=True)),
    }


def main() -> int:
    """Long because it is the benchmark's outline: the options, the two cases alternated A B, their tables."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3, help="users (peer processes)")
    ap.add_argument("--pairs", type=int, default=5, help="A B pairs per case (≥ 3 for a median)")
    ap.add_argument("--lockstep-s", type=float, default=10.0, help="duration_s of every lockstep run")
    ap.add_argument("--realtime-s", type=float, default=5.0, help="duration_s of every realtime run")
    ap.add_argument("--json", help="write every measurement to this file")
    args = ap.parse_args()

    out: dict[str, Any] = {
        "benchmark": "security",
        "command": " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
        "A": A_MODE,
        "B": B_MODE,
        "n": args.n,
        "pairs": args.pairs,
        "lockstep_s": args.lockstep_s,
        "realtime_s": args.realtime_s,
        "cpu_count": os.cpu_count(),
        "load_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "cases": {},
    }

    def save() -> None:
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=2) + "\n")

    def keeper(case: str) -> Callable[[list[dict]], None]:
        def keep(rows: list[dict]) -> None:
            out["cases"][case] = {"pairs": rows}
            last = rows[-1]
            print(
                f"[{case} pair {last['pair']}] "
                + "  ".join(
                    f"{tag}: {r['steps_per_s']:.0f} steps/s, {fmt(r['cpu_us_per_step'], '.1f')} µs/step, "
                    f"miss {pct(r['miss_rate'])}, execute {r['execute_s']:.2f} s, setup {r['setup_s']:.2f} s, "
                    f"steal {pct(r['steal'])}"
                    for tag, r in (("A", last["A"]), ("B", last["B"]))
                ),
                flush=True,
            )
            save()

        return keep

    n = args.n
    try:
        lock = alternate(
            args.pairs,
            lambda: one_run(n, "lockstep", args.lockstep_s, A_MODE),
            lambda: one_run(n, "lockstep", args.lockstep_s, B_MODE),
            keeper("lockstep"),
        )
        real = alternate(
            args.pairs,
            lambda: one_run(n, "realtime", args.realtime_s, A_MODE),
            lambda: one_run(n, "realtime", args.realtime_s, B_MODE),
            keeper("realtime"),
        )
    except RunFailed as exc:
        out["failure"] = str(exc)
        save()
        raise

    rows = {"lockstep": lock, "realtime": real}
    stats: dict[str, dict[str, Any]] = {
        case: {key: quantity_stats(rows[case], key) for key, _, _ in QUANTITIES[case]} for case in QUANTITIES
    }
    stats["realtime"]["miss_rate"] = miss_rates(real)
    steal = [r[k]["steal"] for case in rows.values() for r in case for k in ("A", "B") if r[k]["steal"] is not None]
    out["cases"] = {case: {"pairs": rows[case], **stats[case]} for case in rows}
    out["steal_range"] = [min(steal), max(steal)] if steal else None
    out["steal_median"] = statistics.median(steal) if steal else None
    out["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")

    for case, quantities in QUANTITIES.items():
        seconds = args.lockstep_s if case == "lockstep" else args.realtime_s
        for key, title, spec in quantities:
            print_table(title.format(seconds=seconds), rows[case], key, spec, stats[case][key])
    m = stats["realtime"]["miss_rate"]
    print(f"\nrealtime deadline miss rate   (A = {A_MODE}, B = {B_MODE})")
    for r in real:
        print(f"  {r['pair']:>4}  A {pct(r['A']['miss_rate']):>8}  B {pct(r['B']['miss_rate']):>8}")
    print(
        f"  median A {pct(m['median_A'])} [{pct(m['range_A'][0])}–{pct(m['range_A'][1])}]"
        f"   median B {pct(m['median_B'])} [{pct(m['range_B'][0])}–{pct(m['range_B'][1])}]"
    )
    if steal:
        print(
            f"\nCPU steal over all runs: median {pct(out['steal_median'])}, range {pct(min(steal))}–{pct(max(steal))}"
        )
    save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
