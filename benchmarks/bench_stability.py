"""The exact analysis's methods against each other, as ratios measured in the same minutes (not a
timed test).

    python benchmarks/bench_stability.py [--pairs 3] [--n 16] [--delay-ms 50] [--json FILE]

A: the boundary along K_T (``stability.boundary(cfg, "coordination.stiffness")``, the paper's
scaling config with N users, one delay, m_O = 2 kg) through the full dense matrix (the modal
path switched off in this process); B: the same search as the analysis takes it (a symmetric
config: two modes, orchestrator/analysis/modal.py). Alternated A B A B; per pair the ratio A/B
(how many times faster B is), their median, the two boundaries' relative difference (the same
boundary to 1e-6 is the aim), and the hypervisor's CPU steal during each (/proc/stat).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from haptic_coop import load_config
from haptic_coop.orchestrator.analysis import modal
from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between


def _timed(cfg: dict, dense: bool) -> tuple[float, float, float]:
    symmetry = modal.symmetry
    if dense:
        modal.symmetry = lambda *a: None  # type: ignore[assignment]
    try:
        t0, start = cpu_ticks(), time.perf_counter()
        value = st.boundary(cfg, "coordination.stiffness").value
        wall = time.perf_counter() - start
        return wall, float(value) if value is not None else float("nan"), steal_between(t0, cpu_ticks())
    finally:
        modal.symmetry = symmetry


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--delay-ms", type=float, default=50.0)
    ap.add_argument("--json", help="also write the result here")
    args = ap.parse_args()
    changes = {"users": {"count": args.n}, "network.delay_ms": args.delay_ms, "svo.mass_kg": 2.0}
    cfg = load_config("scaling.yaml", changes).model_dump()
    detail, states = st.method_detail(cfg), st.state_count(cfg)
    print(f"N = {args.n}, {args.delay_ms:g} ms: {detail}; dense: {states} states", flush=True)
    pairs = []
    for _ in range(args.pairs):
        a_wall, a_value, a_steal = _timed(cfg, dense=True)
        b_wall, b_value, b_steal = _timed(cfg, dense=False)
        pair = {
            "dense_s": a_wall,
            "modal_s": b_wall,
            "ratio": a_wall / b_wall,
            "dense_boundary": a_value,
            "modal_boundary": b_value,
            "relative_difference": abs(a_value - b_value) / abs(a_value),
            "steal_dense": a_steal,
            "steal_modal": b_steal,
        }
        pairs.append(pair)
        print(json.dumps(pair), flush=True)
    result = {
        "n": args.n,
        "delay_ms": args.delay_ms,
        "method_detail": st.method_detail(cfg),
        "dense_states": st.state_count(cfg),
        "pairs": pairs,
        "median_ratio": statistics.median(p["ratio"] for p in pairs),
        "max_relative_difference": max(p["relative_difference"] for p in pairs),
    }
    print(
        f"modal / dense: ×{result['median_ratio']:.0f} faster (median of {len(pairs)} pairs), "
        f"boundaries equal to {result['max_relative_difference']:.1e} relative"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
