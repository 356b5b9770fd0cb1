"""Benchmark of the model: reference simulation and eigenvalue boundary searches.

    .venv/bin/python benchmarks/bench_model.py [--repeats 5]

Prints the median wall and CPU time of several repeats (the machine may be shared: the
median resists the odd slow run, and CPU time counts only this process).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import load, resolved

ROOT = Path(__file__).resolve().parents[1]


def _cfg(path: str, *overrides: str) -> dict:
    return resolved(load(ROOT / path, list(overrides)))


def median_s(fn, repeats: int) -> tuple[float, float]:
    """Median wall time and median CPU time of this process [s] over ``repeats`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def cases() -> list[tuple[str, callable]]:
    three = _cfg("configs/three_users_avg.yaml", "duration_s=10")
    sixteen = _cfg("configs/three_users_avg.yaml", "duration_s=10", "users={count: 16}", "svo.mass_kg=1.0")
    trad = _cfg("configs/three_users_trad.yaml")
    return [
        ("reference simulation, 3 users × 10 s (10 000 steps)", lambda: simulate(three)),
        ("reference simulation, 16 users × 10 s", lambda: simulate(sixteen)),
        ("eigen boundary, svo.mass_kg (S_13, N=3, to 1e-6)", lambda: stability.boundary(trad, "svo.mass_kg")),
        (
            "eigen boundary, coordination.stiffness (S_13, N=3)",
            lambda: stability.boundary(trad, "coordination.stiffness"),
        ),
        ("one spectral radius, N=3, delay 1 step", lambda: stability.spectral_radius(trad)),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    table = Table(title=f"bench_model: median of {args.repeats} repeats")
    table.add_column("case")
    table.add_column("wall [ms]", justify="right")
    table.add_column("CPU [ms]", justify="right")
    for name, fn in cases():
        fn()  # warm up (imports, caches)
        wall, cpu = median_s(fn, args.repeats)
        table.add_row(name, f"{wall * 1000:.1f}", f"{cpu * 1000:.1f}")
    Console().print(table)


if __name__ == "__main__":
    main()
