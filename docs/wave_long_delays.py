"""The exact verdict of averaged and wave coordination at 500 and 1000 ms (the paper's parameters,
N = 3): 1000 ms is past the dense eigenvalue solve's memory limit, so it is lifted here, in this process
only. About 10 minutes on 2 cores (docs/schemes.md quotes its output).

    python docs/wave_long_delays.py
"""

import time

from haptic_coop import load_config
from haptic_coop.orchestrator.analysis import stability

stability.MAX_STATES = 10**5  # 6024 states at 1000 steps: a minute or four per dense solve

for delay_ms in (500, 1000):
    for scheme in ("averaged", "wave"):
        cfg = load_config("three_users_avg.yaml", {"scheme": scheme, "network.delay_ms": delay_ms}).model_dump()
        start = time.monotonic()
        phase = stability.phase_verdicts(cfg)[0]
        print(
            f"{scheme:8} {delay_ms:5} ms  {stability.state_count(cfg)} states  ρ = {phase['spectral_radius']:.10f}"
            f"  stable: {phase['stable']}  ({time.monotonic() - start:.0f} s)",
            flush=True,
        )
