"""`orchestrator plot RUN_DIR [--out DIR]`: a saved run's figures drawn again (positions.png, delta.png)."""

from __future__ import annotations

from haptic_coop.orchestrator.cli.common import console, output_dir, print_json, quiet
from haptic_coop.orchestrator.report.compare import read_run
from haptic_coop.orchestrator.report.run_files import figures, saved_lateness


def command(args) -> int:
    run = read_run(args.run)
    out = output_dir(args.out, run.path)
    assert out is not None
    files = []
    for name, write in figures(run.summary, run.trace, saved_lateness(run.path)):  # run's own drawing
        write(out / name)
        files.append(out / name)
    if args.json:
        print_json({"files": [str(p) for p in files]})
    elif not quiet(args):
        console().print("wrote " + ", ".join(str(p) for p in files))
    return 0
