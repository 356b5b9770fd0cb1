"""The exact analysis's methods against each other, as ratios measured in the same minutes (not a
timed test).

    python benchmarks/bench_stability.py --case n16 [--pairs 3] [--json FILE]
    python benchmarks/bench_stability.py --case n1000 [--pairs 2] [--json FILE]
    python benchmarks/bench_stability.py --case sweep64 [--pairs 3] [--json FILE]

The methods, switched in this process (orchestrator/analysis/stability.py, docs/scaling.md):

- ``dense``: the full dense matrix, every verdict an eigenvalue solve, the boundary by scan and
  bisection (the analysis before issue 22);
- ``modal``: the two modes of a symmetric config, each by a dense solve, scan and bisection;
- ``now``: as the analysis takes it: modes, each verdict by counting roots where that is faster,
  each boundary by D-subdivision (crossings) with a verdict on each side.

Cases: ``n16``, the boundary along K_T at N = 16, 50 ms, m_O = 2 kg, dense against now;
``n1000``, N = 1000, 500 ms, m_O = 50 kg, modal against now (the full matrix has a million
states), the bracket checked by each mode's dense eigenvalues; ``sweep64``, a 20 × 20 grid
(delay 1 … 200 ms × m_O 1 … 20 kg) with the K_T boundary at every point at N = 64: modal against
now on 20 of the points (every delay, masses spread), then the whole grid by now. Alternated
A B A B; per pair the ratio A/B, their median, the boundaries' largest relative difference (1e-6 is the aim), the
hypervisor's CPU steal during each (/proc/stat), and the process's peak memory.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import statistics
import time
from typing import Any, Callable, Iterator

import numpy as np

from haptic_coop import load_config
from haptic_coop.orchestrator.analysis import modal
from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between

KEY = "coordination.stiffness"


@contextlib.contextmanager
def method(name: str) -> Iterator[None]:
    """The analysis as ``name`` (module docstring) takes it, in this process."""
    saved = modal.symmetry, st._counts, st._crossing_bracket
    if name in ("dense", "modal"):
        st._counts = lambda *a, **k: False  # type: ignore[assignment]
        st._crossing_bracket = lambda *a, **k: None  # type: ignore[assignment]
    if name == "dense":
        modal.symmetry = lambda *a, **k: None  # type: ignore[assignment]
    try:
        yield
    finally:
        modal.symmetry, st._counts, st._crossing_bracket = saved


def timed(name: str, work: Callable[[], Any]) -> tuple[float, Any, float]:
    with method(name):
        t0, start = cpu_ticks(), time.perf_counter()
        value = work()
        return time.perf_counter() - start, value, steal_between(t0, cpu_ticks())


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def scaling_cfg(n: int, delay_ms: float, mass: float) -> dict:
    return load_config(
        "scaling.yaml", {"users": {"count": n}, "network.delay_ms": delay_ms, "svo.mass_kg": mass}
    ).model_dump()


def boundary_of(cfg: dict) -> Callable[[], float]:
    def work() -> float:
        value = st.boundary(cfg, KEY).value
        return float("nan") if value is None else float(value)

    return work


def pairs_of(a: str, b: str, work_a: Callable[[], Any], work_b: Callable[[], Any], count: int, diff) -> list[dict]:
    out = []
    for _ in range(count):
        a_wall, a_value, a_steal = timed(a, work_a)
        b_wall, b_value, b_steal = timed(b, work_b)
        pair = {
            f"{a}_s": a_wall,
            f"{b}_s": b_wall,
            "ratio": a_wall / b_wall,
            "relative_difference": diff(a_value, b_value),
            f"steal_{a}": a_steal,
            f"steal_{b}": b_steal,
        }
        out.append(pair)
        print(json.dumps(pair), flush=True)
    return out


def relative(a: float, b: float) -> float:
    return abs(a - b) / abs(a)


def case_n16(count: int) -> dict:
    cfg = scaling_cfg(16, 50.0, 2.0)
    print(f"N = 16, 50 ms: {st.method_detail(cfg)}; the full matrix: {st.state_count(cfg)} states", flush=True)
    pairs = pairs_of("dense", "now", boundary_of(cfg), boundary_of(cfg), count, relative)
    return {"case": "n16", "boundary_n_per_m": boundary_of(cfg)(), "pairs": pairs}


def dense_mode_verdict(cfg: dict) -> bool:
    """Each mode's dense eigenvalues (the independent check of a count)."""
    live = list(range(len(cfg["users"])))
    return all(float(np.max(np.abs(p.deflate(p.matrix)))) < 1.0 - st.MARGINAL_TOL for p in st._pieces(cfg, live))


def case_n1000(count: int) -> dict:
    cfg = scaling_cfg(1000, 500.0, 50.0)
    print(f"N = 1000, 500 ms, m_O = 50 kg: {st.method_detail(cfg)}", flush=True)
    pairs = pairs_of("modal", "now", boundary_of(cfg), boundary_of(cfg), count, relative)
    b = st.boundary(cfg, KEY)
    assert b.bracket is not None
    good, bad = b.bracket
    check = {
        "bracket_n_per_m": [good, bad],
        "evaluations": b.evaluations,
        "dense_modes_stable_at_good": dense_mode_verdict(variant(cfg, {KEY: good}, validate_result=False)),
        "dense_modes_stable_at_bad": dense_mode_verdict(variant(cfg, {KEY: bad}, validate_result=False)),
    }
    print(json.dumps(check), flush=True)
    return {"case": "n1000", "boundary_n_per_m": good, "check": check, "pairs": pairs}


SWEEP_DELAYS = [float(round(d)) for d in np.linspace(1, 200, 20)]
SWEEP_MASSES = [float(m) for m in range(1, 21)]


def case_sweep64(count: int) -> dict:
    from haptic_coop import sweep

    base = scaling_cfg(64, 1.0, 1.0)
    points = [(d, m) for d in SWEEP_DELAYS for m in SWEEP_MASSES]
    sample = [(SWEEP_DELAYS[i], SWEEP_MASSES[(7 * i) % 20]) for i in range(20)]  # every delay, masses spread

    def boundaries(grid: list[tuple[float, float]]) -> Callable[[], list[float]]:
        def work() -> list[float]:
            out = []
            for d, m in grid:
                cfg = variant(base, {"network.delay_ms": d, "svo.mass_kg": m}, validate_result=False)
                value = st.boundary(cfg, KEY).value
                out.append(float("nan") if value is None else float(value))
            return out

        return work

    def worst(a: list[float], b: list[float]) -> float:
        return max((relative(x, y) for x, y in zip(a, b, strict=True) if np.isfinite(x)), default=0.0)

    print(f"N = 64: {len(points)} points, modal against now on {len(sample)} of them", flush=True)
    pairs = pairs_of("modal", "now", boundaries(sample), boundaries(sample), count, worst)
    whole = {}
    for jobs in (1, 2):
        t0, start = cpu_ticks(), time.perf_counter()
        result = sweep(base, {"network.delay_ms": SWEEP_DELAYS, "svo.mass_kg": SWEEP_MASSES}, boundary=KEY, jobs=jobs)
        whole[f"jobs_{jobs}"] = {
            "wall_s": time.perf_counter() - start,
            "steal": steal_between(t0, cpu_ticks()),
            "failed": result.summary["n_failed"],
        }
        print(json.dumps({"grid": f"{len(points)} points", "jobs": jobs, **whole[f"jobs_{jobs}"]}), flush=True)
    return {"case": "sweep64", "points": len(points), "sample": len(sample), "pairs": pairs, "whole_grid_now": whole}


CASES = {"n16": case_n16, "n1000": case_n1000, "sweep64": case_sweep64}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=sorted(CASES), default="n16")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--json", help="also write the result here")
    args = ap.parse_args()
    result = CASES[args.case](args.pairs)
    result["median_ratio"] = statistics.median(p["ratio"] for p in result["pairs"])
    result["ratio_range"] = [min(p["ratio"] for p in result["pairs"]), max(p["ratio"] for p in result["pairs"])]
    result["max_relative_difference"] = max(p["relative_difference"] for p in result["pairs"])
    result["max_steal"] = max(v for p in result["pairs"] for k, v in p.items() if k.startswith("steal"))
    result["peak_memory_mib"] = peak_mib()
    print(
        f"{args.case}: ×{result['median_ratio']:.0f} faster (median of {len(result['pairs'])} pairs, "
        f"{result['ratio_range'][0]:.0f}–{result['ratio_range'][1]:.0f}), boundaries equal to "
        f"{result['max_relative_difference']:.1e} relative; steal ≤ {100 * result['max_steal']:.2f} %; "
        f"peak memory {result['peak_memory_mib']:.0f} MiB"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
