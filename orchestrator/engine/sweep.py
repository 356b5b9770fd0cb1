"""One point of ``orchestrator sweep``: what every executor (this process, local workers, a Dask
worker) runs, by method: the exact verdict, the reference simulation, or a lockstep run of real peers."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from haptic_coop.orchestrator.analysis import sweep as grid_sweep
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.variant import variant

METHODS = ("eigen", "simulate", "lockstep")

__all__ = ["METHODS", "Point", "evaluate_lockstep", "evaluate_point"]


@dataclass(frozen=True)
class Point:
    """One grid point as a worker receives it: its place in the grid, its resolved config, what to compute.

    ``method``: one of METHODS; ``boundary``: also the exact boundary along this key (svo.mass_kg or
    coordination.stiffness), or None."""

    index: int
    config: dict[str, Any]
    method: str
    boundary: str | None = None


def evaluate_lockstep(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """One lockstep run of the config's N peers: final positions [m], Δ final [m], stable, reference error [m]."""
    from haptic_coop.orchestrator.engine.run import execute

    s = execute(variant(cfg, {"clock": "lockstep"}), join_timeout_s=60.0).summary
    return {
        "stable": s.get("stable"),
        "delta_final_m": s.get("delta_final_m"),
        "positions_final_m": s.get("positions_final_m"),
        "reference_max_error_m": s.get("reference_max_error_m"),
        "wall_s": s.get("wall_s"),
        "exit_status": s.get("exit_status"),
        "error": s.get("error"),
        "diverged_step": (s.get("diverged") or {}).get("step"),  # the run stopped there (peer.model.divergence)
    }


def evaluate_point(point: Point) -> dict[str, Any]:
    """The computed columns of ``point``'s row (the varied keys' values are the caller's)."""
    if point.method == "eigen":
        row = grid_sweep.evaluate_eigen(point.config)
    elif point.method == "simulate":
        row = grid_sweep.evaluate_simulate(point.config)
    elif point.method == "lockstep":
        row = evaluate_lockstep(point.config)
    else:
        raise ConfigError(f"--method: must be one of {list(METHODS)}, got {point.method!r}")
    if point.boundary:
        row.update(grid_sweep.evaluate_boundary(point.config, point.boundary))
    return row
