"""Sweep executors and the package's import, as ratios measured in the same minutes (not timed tests).

    python benchmarks/bench_sweep.py jobs [--pairs 5] [--json FILE]
    python benchmarks/bench_sweep.py cluster [--pairs 3] [--points 8] [--json FILE]
    python benchmarks/bench_sweep.py import [--repeats 7]

``jobs``: ``orchestrator sweep … --jobs 1`` (A) against ``--jobs 2`` (B), alternated A B A B, for
three grids of >= 100 points: the reference simulation (three users, 5 s each), the exact
boundary search (``--boundary svo.mass_kg``, three users) and the exact verdict at N = 8 with
delays of 1-10 steps (a 48-192-state eigenvalue problem per point). Throughput is points over the
sweep's own wall time (``wall_s`` of its JSON: the pool's start included, the interpreter's not).
Beside them, C: two copies of A started together, no executor at all: what two independent
processes get from this machine's two cores (C/A), the ceiling B/A is read against.

``cluster``: a lockstep sweep (N = 2 peers, 1 s per point) with ``--jobs 2`` (A) against a Dask
cluster of two single-threaded workers on 127.0.0.1 (B, ``--scheduler``; the cluster is started
once, before the first pair). The aim: B/A >= 0.9 (the engine's overhead is small).

``import``: ``import haptic_coop`` in a fresh interpreter, its cumulative time from
``python -X importtime`` (median of ``--repeats``); beside it the interpreter's own start
(``python -c pass``), the baseline. The aim: <= 0.5 s.

Every ratio is reported per pair with the median, and the hypervisor's CPU steal over each run
(/proc/stat): on a shared VM absolute speeds drift, ratios measured in the same minutes do not.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between

GRIDS = {
    "simulate, 3 users × 5 s": (
        ["three_users_avg.yaml", "--method", "simulate", "--set", "duration_s=5"],
        ["--vary", "svo.mass_kg=0.08:0.179:0.001"],
    ),
    "eigen boundary search, 3 users": (
        ["three_users_avg.yaml", "--boundary", "svo.mass_kg"],
        ["--vary", "coordination.stiffness=1000:20800:200"],
    ),
    "eigen verdict, 8 users, 1-10 steps": (
        ["scaling.yaml", "--set", "users={count: 8}"],
        ["--vary", "network.delay_ms=1:10", "--vary", "svo.mass_kg=0.1:1.0:0.1"],
    ),
}


def _command(args: list[str], extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "haptic_coop.orchestrator", "sweep", *args, *extra, "--json"]


def _result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(proc.args)}: exit {proc.returncode}: {err.strip()}")
    return json.loads(out)


def _sweep(args: list[str], extra: list[str], copies: int = 1) -> tuple[float, int, float | None]:
    """(points per second of the sweeps' own wall time, points of one, steal over the commands):
    ``copies`` identical sweeps started together, their points over the longest wall time."""
    before = cpu_ticks()
    procs = [
        subprocess.Popen(_command(args, extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(copies)
    ]
    results = [_result(p) for p in procs]
    points = results[0]["n_points"]
    return copies * points / max(r["wall_s"] for r in results), points, steal_between(before, cpu_ticks())


def _pairs(name: str, a: list[str], b: list[str], pairs: int, args: list[str], ceiling: bool = False) -> dict:
    """A B (and, with ``ceiling``, C: two copies of A at once) alternated ``pairs`` times."""
    ratios, ceilings, steals, rates = [], [], [], []
    points = 0
    for _ in range(pairs):
        rate_a, points, steal_a = _sweep(args, a)
        rate_b, _, steal_b = _sweep(args, b)
        ratios.append(rate_b / rate_a)
        rates.append((rate_a, rate_b))
        steals += [s for s in (steal_a, steal_b) if s is not None]
        if ceiling:
            rate_c, _, steal_c = _sweep(args, a, copies=2)
            ceilings.append(rate_c / rate_a)
            steals += [steal_c] if steal_c is not None else []
    out = {
        "grid": name,
        "points": points,
        "ratios": ratios,
        "median_ratio": statistics.median(ratios),
        "ceiling_ratios": ceilings,
        "median_ceiling": statistics.median(ceilings) if ceilings else None,
        "points_per_s": rates,
        "steal_max": max(steals) if steals else None,
    }
    line = f"{name:36s} {points:4d} points  B/A ×{out['median_ratio']:.2f} ({', '.join(f'{r:.2f}' for r in ratios)})"
    if ceilings:
        line += f"  C/A ×{out['median_ceiling']:.2f} ({', '.join(f'{r:.2f}' for r in ceilings)})"
    line += f"  A {statistics.median(r[0] for r in rates):.1f} points/s  steal ≤ {100 * (out['steal_max'] or 0):.1f} %"
    print(line, flush=True)
    return out


def jobs_mode(pairs: int) -> list[dict]:
    return [
        _pairs(name, [*vary, "--jobs", "1"], [*vary, "--jobs", "2"], pairs, base, ceiling=True)
        for name, (base, vary) in GRIDS.items()
    ]


def _start_cluster(folder: Path, workers: int) -> tuple[str, list[subprocess.Popen]]:
    file = folder / "scheduler.json"
    common = ["--no-dashboard", "--host", "127.0.0.1"]
    dask = [sys.executable, "-m", "dask"]
    log = open(folder / "cluster.log", "w")
    procs = [
        subprocess.Popen(
            [*dask, "scheduler", "--port", "0", "--scheduler-file", str(file), *common],
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
    ]
    deadline = time.monotonic() + 60
    while not file.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(file.read_text())["address"]
    for _ in range(workers):
        procs.append(
            subprocess.Popen(
                [*dask, "worker", address, "--nthreads", "1", *common], stdout=log, stderr=log, start_new_session=True
            )
        )
    from distributed import Client

    with Client(address, timeout="30s", set_as_default=False) as client:
        client.wait_for_workers(workers, timeout=60)
    return address, procs


def cluster_mode(pairs: int, points: int) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        address, procs = _start_cluster(Path(folder), 2)
        try:
            base = ["scaling.yaml", "--method", "lockstep", "--set", "users={count: 2}", "--set", "duration_s=1"]
            vary = ["--vary", f"svo.mass_kg=0.2:{0.2 + 0.1 * (points - 1):.1f}:0.1"]
            return _pairs(
                f"lockstep, 2 peers × 1 s, {points} points",
                [*vary, "--jobs", "2"],
                [*vary, "--scheduler", address],
                pairs,
                base,
            )
        finally:
            for p in procs:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(10)


def _importtime(module: str | None) -> float:
    """Seconds: the cumulative import time of ``module`` (python -X importtime), or, for None, the
    wall time of ``python -c pass``."""
    if module is None:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        return time.perf_counter() - start
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", f"import {module}"], capture_output=True, text=True, check=True
    )
    for line in proc.stderr.splitlines():
        parts = [p.strip() for p in line.split("|")]
        if len(parts) == 3 and parts[2] == module:
            return int(parts[1]) / 1e6
    raise SystemExit(f"no importtime line for {module}")


def import_mode(repeats: int) -> dict:
    imports = [_importtime("haptic_coop") for _ in range(repeats)]
    starts = [_importtime(None) for _ in range(repeats)]
    out = {"import_s": statistics.median(imports), "interpreter_start_s": statistics.median(starts)}
    print(
        f"import haptic_coop: {1000 * out['import_s']:.1f} ms (median of {repeats}); "
        f"python -c pass: {1000 * out['interpreter_start_s']:.0f} ms; "
        f"import / start ×{out['import_s'] / out['interpreter_start_s']:.2f}"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["jobs", "cluster", "import"])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args()
    if args.mode == "jobs":
        result: object = jobs_mode(args.pairs)
    elif args.mode == "cluster":
        result = cluster_mode(args.pairs, args.points)
    else:
        result = import_mode(args.repeats)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
