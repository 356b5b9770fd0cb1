"""`orchestrator plot RUN_DIR [--out DIR]`: a saved run's figures drawn again (positions.png, delta.png)."""

from __future__ import annotations

from haptic_coop.orchestrator.cli.common import console, output_dir, print_json, quiet
from haptic_coop.orchestrator.report.compare import read_run
from haptic_coop.orchestrator.report.plots import plot_delta, plot_positions, run_title


def command(args) -> int:
    run = read_run(args.run)
    out = output_dir(args.out, run.path)
    assert out is not None
    cfg, s = run.config, run.summary
    title = run_title(cfg, s.get("clock", "reference"))
    events = (s.get("membership") or {}).get("events")
    files = [
        plot_positions(run.trace, out / "positions.png", title, events),
        plot_delta(run.trace, out / "delta.png", title, events),
    ]
    if args.json:
        print_json({"files": [str(p) for p in files]})
    elif not quiet(args):
        console().print("wrote " + ", ".join(str(p) for p in files))
    return 0
