"""The ``lockstep`` method of ``orchestrator sweep``: one run of real peers per grid point."""

from __future__ import annotations

from typing import Any, Mapping

from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.orchestrator.engine.run import execute


def evaluate_lockstep(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """One lockstep run of the config's N peers: final positions [m], Δ final [m], stable, reference error [m]."""
    s = execute(variant(cfg, {"clock": "lockstep"}), join_timeout_s=60.0).summary
    return {
        "stable": s.get("stable"),
        "delta_final_m": s.get("delta_final_m"),
        "positions_final_m": s.get("positions_final_m"),
        "reference_max_error_m": s.get("reference_max_error_m"),
        "wall_s": s.get("wall_s"),
        "exit_status": s.get("exit_status"),
        "error": s.get("error"),
    }
