"""How long the shim takes to schedule a run's links: 240 links (16 users) of 10 001 messages (10 s at 1 kHz).

    .venv/bin/python benchmarks/bench_shim.py [--repeat 3] [--new] [--repo PATH]

Per network configuration, the best of ``--repeat`` passes over all 240 links of
network.shim.schedule.link_schedule, as every run does before it starts (each peer for its
incoming links, the reference for all). The default set is what existed before netem's
newer options; ``--new`` times those (reorder, corrupt, rate, slots, a full queue).
``--repo PATH`` imports the shim from another checkout instead (an A/B against main:
alternate the two commands).
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import shutil
import sys
import tempfile
import time
from pathlib import Path

_RATE = {"packet_overhead": 0, "cell_size": 0, "cell_overhead": 0}
_SLOT = {"max_delay_ms": None, "distribution": None, "delay_ms": None, "jitter_ms": None, "packets": 0, "bytes": 0}
CLASSIC = {
    "constant delay": {"delay_ms": 1.0},
    "jitter + loss": {"delay_ms": 5.0, "jitter_ms": 2.0, "loss": 5.0, "seed": 1},
    "correlated jitter + loss, duplicate": {
        "delay_ms": 5.0,
        "jitter_ms": 2.0,
        "jitter_correlation": 25.0,
        "loss": 5.0,
        "loss_correlation": 20.0,
        "duplicate": 5.0,
        "seed": 1,
    },
    "gemodel": {"delay_ms": 5.0, "gemodel": {"p": 2.0, "r": 30.0, "one_minus_h": 100.0, "one_minus_k": 0.0}, "seed": 1},
}
NEW = {
    "reorder + duplicate + corrupt": {
        "delay_ms": 5.0,
        "jitter_ms": 2.0,
        "duplicate": 10.0,
        "corrupt": 2.0,
        "reorder": {"percent": 20.0, "correlation": 0.0, "gap": 2},
        "seed": 1,
    },
    "rate 2 Mbit/s": {"delay_ms": 5.0, "jitter_ms": 1.0, "rate": {"bits_per_s": 2e6, **_RATE}, "seed": 1},
    "rate 1 Mbit/s, full queue (simulated)": {"delay_ms": 5.0, "rate": {"bits_per_s": 1e6, **_RATE}, "seed": 1},
    "slot 1-3 ms (simulated)": {
        "delay_ms": 5.0,
        "slot": {**_SLOT, "min_delay_ms": 1.0, "max_delay_ms": 3.0},
        "seed": 1,
    },
}


def _link_schedule(repo: str | None):
    """link_schedule from the installed package, or from the checkout ``repo``: one whose root is the
    package (a view named haptic_coop on sys.path), or an older one with network/ at its top."""
    if repo is None:
        from haptic_coop.network.shim.schedule import link_schedule

        return link_schedule
    root = Path(repo).resolve()
    if (root / "__init__.py").exists():
        view = Path(tempfile.mkdtemp(prefix="bench-shim-"))
        atexit.register(shutil.rmtree, view, True)
        (view / "haptic_coop").symlink_to(root)
        sys.path.insert(0, str(view))
        return importlib.import_module("haptic_coop.network.shim.schedule").link_schedule
    sys.path.insert(0, str(root))
    return importlib.import_module("network.shim.schedule").link_schedule


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--new", action="store_true", help="time netem's newer options instead")
    ap.add_argument("--repo", help="import network.shim from this checkout")
    args = ap.parse_args()
    link_schedule = _link_schedule(args.repo)

    for name, network in (NEW if args.new else CLASSIC).items():
        best = float("inf")
        for _ in range(args.repeat):
            t = time.perf_counter()
            for src in range(16):
                for dst in range(16):
                    if src != dst:
                        link_schedule(network, src, dst, 10_001, 1000.0)
            best = min(best, time.perf_counter() - t)
        print(f"{name:40s} {best:7.3f} s for 240 links")


if __name__ == "__main__":
    main()
