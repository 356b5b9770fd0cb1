"""Short commands' wall time on a base commit (A) against this working tree (B), as ratios measured in
the same minutes (not timed tests).

    python benchmarks/bench_cli.py --base c4816a0 [--pairs 7] [--json FILE]

A runs the package from a detached git worktree of ``--base``, B from this tree, each put first on
PYTHONPATH the same way (so each side's peers are its own too). Each command is
run A B A B …, one warm-up pair first; per pair B/A, the median and range, and the hypervisor's CPU
steal over each run (/proc/stat). These commands are mostly the interpreter's start and imports, so
this is where an import moved or a wait added at start-up shows.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between

ROOT = Path(__file__).resolve().parent.parent
CONFIG = str(ROOT / "configs" / "three_users_avg.yaml")
# name: the orchestrator's arguments (``{out}``: a fresh folder per run)
COMMANDS = {
    "config --json": ["config", CONFIG, "--json"],
    "simulate --no-plots --json (0.3 s)": ["simulate", CONFIG, "--set", "duration_s=0.3", "--no-plots", "--json"],
    "run --clock lockstep --no-plots (0.3 s, N = 3)": [
        *("run", CONFIG, "--clock", "lockstep", "--set", "duration_s=0.3", "--no-plots", "--json"),
    ],
}
WRITES = ("simulate", "run")  # these take --out


def once(args: list[str], env: dict[str, str], work: Path) -> tuple[float, float | None]:
    """(wall seconds, steal fraction) of one run of the orchestrator with ``args``."""
    if args[0] in WRITES:
        args = [*args, "--out", tempfile.mkdtemp(dir=work)]
    ticks, start = cpu_ticks(), time.monotonic()
    cmd = [sys.executable, "-m", "haptic_coop.orchestrator", *args]
    subprocess.run(cmd, env=env, cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    return time.monotonic() - start, steal_between(ticks, cpu_ticks())


def tree_env(tree: Path, work: Path, name: str) -> dict[str, str]:
    """The environment that runs ``haptic_coop`` from the folder ``tree``. Both sides are found the
    same way: a PYTHONPATH entry ``work/name`` holding a link to their tree, compiled."""
    (work / name).mkdir()
    (work / name / "haptic_coop").symlink_to(tree)
    # compiled once, now: under PYTHONDONTWRITEBYTECODE a tree without .pyc files is compiled anew
    # by every run (a fresh worktree measured ×1.1 of itself compiled)
    subprocess.run([sys.executable, "-m", "compileall", "-q", "-x", r"/\.venv/|/build/", str(tree)], check=True)
    return {**os.environ, "PYTHONPATH": str(work / name)}


def base_tree(commit: str, work: Path) -> dict[str, str]:
    """The environment that runs ``haptic_coop`` from a worktree of ``commit`` (made under ``work``)."""
    tree = work / "base"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), commit], check=True)
    return tree_env(tree, work, "path_a")


def compare(pairs: int, env_a: dict[str, str], env_b: dict[str, str], work: Path) -> dict[str, dict]:
    out = {}
    for name, args in COMMANDS.items():
        once(args, env_a, work), once(args, env_b, work)  # warm the page cache for both
        rows = []
        for _ in range(pairs):
            (a, steal_a), (b, steal_b) = once(args, env_a, work), once(args, env_b, work)
            rows.append(
                {"A_s": round(a, 4), "B_s": round(b, 4), "B_over_A": round(b / a, 4), "steal": [steal_a, steal_b]}
            )
        ratios = [r["B_over_A"] for r in rows]
        steal = [s for r in rows for s in r["steal"] if s is not None]
        out[name] = {
            "pairs": rows,
            "median_B_over_A": statistics.median(ratios),
            "range": [min(ratios), max(ratios)],
            "median_A_s": statistics.median(r["A_s"] for r in rows),
            "median_B_s": statistics.median(r["B_s"] for r in rows),
            "steal_max": max(steal) if steal else None,
        }
        o = out[name]
        print(
            f"{name}: B/A {o['median_B_over_A']:.2f} ({o['range'][0]:.2f}–{o['range'][1]:.2f}), "
            f"A {o['median_A_s']:.2f} s, B {o['median_B_s']:.2f} s, steal ≤ {o['steal_max'] or 0:.2%}",
            flush=True,
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the commit A runs (B: this working tree)")
    ap.add_argument("--pairs", type=int, default=7)
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    work = Path(tempfile.mkdtemp(prefix="bench-cli-"))
    try:
        results = compare(args.pairs, base_tree(args.base, work), tree_env(ROOT, work, "path_b"), work)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(work / "base")], check=False)
        subprocess.run(["rm", "-rf", str(work)], check=False)
    if args.json:
        record = {"base": args.base, "head": head.strip(), "pairs": args.pairs, "commands": results}
        Path(args.json).write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
