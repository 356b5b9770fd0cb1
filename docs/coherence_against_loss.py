"""Coherence against loss, every built-in scheme but traditional (unstable here): the paper's
parameters, N = 3, 10 ms, 10 s. Δ(t) over the users (eq. 16), its largest value over the run and
its final one, and the spread of the final copy positions (max − min: the drift). About a minute
on 2 cores (docs/schemes.md quotes its output).

    python docs/coherence_against_loss.py
"""

import numpy as np

from haptic_coop import load_config
from haptic_coop.orchestrator.analysis.metrics import delta_live
from haptic_coop.orchestrator.analysis.reference import simulate

print("scheme       loss [%]   max Δ(t) [mm]   final Δ [mm]   final spread [mm]")
for scheme in ("averaged", "wave", "centralized"):
    for loss in (0, 1, 5, 10, 20):
        changes = {"scheme": scheme, "network.delay_ms": 10, "network.loss": loss, "duration_s": 10}
        cfg = load_config("three_users_avg.yaml", changes).model_dump()
        trace = simulate(cfg)
        d = delta_live(trace.x_copy, trace.viewers) * 1e3
        final = trace.x_copy[-1][trace.viewers[-1]] * 1e3
        print(f"{scheme:12} {loss:8}   {np.nanmax(d):13.4g}   {d[-1]:12.4g}   {np.ptp(final):17.4g}")
