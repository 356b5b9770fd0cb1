"""The files of ``orchestrator scale``: scale.json, scale.csv, scale_mass.png and (if measured) realtime.png."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from haptic_coop.orchestrator.analysis import scaling
from haptic_coop.orchestrator.report.analysis_plots import plot_mass, plot_realtime


def write_scale(out: Path, result: dict) -> list[Path]:
    """scale.json, scale.csv, scale_mass.png and (if measured) realtime.png in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "scale.json", out / "scale.csv"]
    paths[0].write_text(json.dumps(result, indent=2) + "\n")
    fields = [k for k in result["rows"][0] if k != "distributed"]
    with open(paths[1], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(result["rows"])
    rows = [
        scaling.ScaleRow(
            **{k: (tuple(v) if k.endswith("bracket") and v else v) for k, v in r.items() if k != "distributed"}
        )
        for r in result["rows"]
    ]
    paths.append(plot_mass(rows, out / "scale_mass.png", f"{result['name']}: minimum stable SVO mass"))
    if result.get("realtime"):
        paths.append(
            plot_realtime(result["realtime"], out / "realtime.png", f"{result['name']}: real peer processes at 1 kHz")
        )
    return paths
