"""``stability``: a config's stability boundary along one key (``orchestrator stability``'s computation)."""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Any, Callable

from haptic_coop.orchestrator.analysis import stability as exact
from haptic_coop.orchestrator.analysis.sweep import max_stable_delay_steps
from haptic_coop.orchestrator.api.config import ConfigSource, config_dict
from haptic_coop.orchestrator.api.errors import RunNotMade
from haptic_coop.orchestrator.api.results import Boundary
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model.params import human_indices

DELAY = "network.delay_ms"
METHODS = (*exact.METHODS, "distributed")

__all__ = ["DELAY", "METHODS", "boundary_summary", "distributed_summary", "max_delay_summary", "stability"]


def boundary_summary(
    cfg: dict, vary: str, method: str = "eigen", on_verdict: Callable[[float, bool], None] | None = None
) -> dict[str, Any]:
    """The boundary along svo.mass_kg, coordination.stiffness or coupling.stiffness by eigenvalues or simulation, with
    the config's own verdict and, with joins and leaves, each membership phase's."""
    start = time.perf_counter()
    b = exact.boundary(cfg, vary, method=method, on_verdict=on_verdict)
    wall = time.perf_counter() - start
    section, key = vary.split(".")
    try:
        rho, stable, phases = exact.spectral_radius(cfg), exact.is_stable(cfg), exact.phase_verdicts(cfg)
    except ConfigError:  # past the dense eigenvalue solve's states: the simulated verdict alone
        if method == "eigen":
            raise
        rho, stable, phases = None, exact.simulate_stable(cfg), []
    critical = None  # the mode that crosses: the worst phase's just past the boundary (where it splits into modes)
    if b.bracket:
        try:
            past = exact.phase_verdicts(variant(cfg, {vary: b.bracket[1]}, validate_result=False))
            critical = max(past, key=lambda v: v["spectral_radius"] or 0.0)["critical_mode"]
        except ConfigError:
            pass
    return {
        "vary": vary,
        "method": method,
        "boundary": b.value,
        "stable_side": b.stable_side,
        "bracket": list(b.bracket) if b.bracket else None,
        "resolution": b.resolution,
        "evaluations": b.evaluations,
        "note": b.note,
        "config_value": float(cfg[section][key]),
        "spectral_radius": rho,
        "stable": stable,
        "n_users": len(human_indices(cfg)),
        "scheme": cfg["scheme"],
        "integrator": cfg["integrator"],
        "delay_steps": exact.max_delay_steps(cfg),
        "phases": phases,
        "critical_mode": critical,
        "wall_s": wall,
    }


def max_delay_summary(cfg: dict, on_step: Callable[[int], None] | None = None) -> dict[str, Any]:
    """The largest stable delay [ms], by whole delay steps from 1 (eigenvalues)."""
    start = time.perf_counter()
    last, scanned = max_stable_delay_steps(cfg, on_step=on_step)
    rate = float(cfg["rate_hz"])
    return {
        "vary": DELAY,
        "method": "eigen",
        "boundary": None if last is None else last * 1000.0 / rate,
        "boundary_steps": last,
        "first_unstable_steps": scanned if last is None or last < scanned else None,
        "stable_side": "below",
        "config_value": float(cfg["network"]["delay_ms"]),
        "stable": exact.is_stable(cfg),
        "n_users": len(human_indices(cfg)),
        "scheme": cfg["scheme"],
        "wall_s": time.perf_counter() - start,
        "note": (
            "unstable already at 1 step"
            if last is None
            else f"stable at every delay up to the scan's end ({scanned} steps)"
            if last == scanned
            else ""
        ),
    }


def distributed_summary(cfg: dict, vary: str, on_run: Callable[[Any], None] | None = None) -> dict[str, Any]:
    """The boundary by bisection over lockstep runs of the config's real peers (RunNotMade if the
    runs could not be made)."""
    from haptic_coop.orchestrator.engine.distributed_stability import (
        DEFAULT_DURATION_S,
        DistributedError,
        distributed_boundary,
    )

    duration = max(float(cfg["duration_s"]), DEFAULT_DURATION_S)
    try:
        b = distributed_boundary(cfg, vary, duration_s=duration, on_run=on_run)
    except DistributedError as exc:
        raise RunNotMade(str(exc)) from None
    section, key = vary.split(".")
    result = {
        "method": "distributed",
        "boundary": b.value,
        "n_users": len(human_indices(cfg)),
        "scheme": cfg["scheme"],
        "config_value": float(cfg[section][key]),
        **b.as_dict(),
    }
    result["runs"] = [asdict(r) for r in b.runs]
    return result


def stability(
    config: ConfigSource,
    vary: str,
    *,
    method: str = "eigen",
    on_verdict: Callable[..., None] | None = None,
) -> Boundary:
    """The stability boundary of ``config`` along ``vary``.

    Parameters
    ----------
    config : Config, str, os.PathLike or Mapping
        What :func:`haptic_coop.load_config` accepts.
    vary : {"svo.mass_kg", "coordination.stiffness", "coupling.stiffness", "network.delay_ms"}
        The key searched: the minimum stable SVO mass m_O [kg], the maximum stable coordination
        stiffness K_T [N/m], the maximum stable device coupler K_VC [N/m], or the largest stable one-way
        delay [ms] (whole steps, eigenvalues).
    method : {"eigen", "simulate", "distributed"}
        The exact verdict from the closed loop's eigenvalues; the reference simulation's divergence
        detector; or lockstep runs of real peer processes (bisection).
    on_verdict : callable, optional
        Progress: ``(value, stable)`` per verdict (eigen, simulate), ``(steps,)`` per delay step, or
        the run's verdict object per lockstep run (distributed).

    Returns
    -------
    Boundary
        ``value`` in the key's unit (None if none was found), ``stable_side``, and ``summary``:
        ``orchestrator stability --json``'s object.
    """
    if vary not in (*exact.VARIABLES, DELAY):
        raise ConfigError(f"--vary: must be one of {[*exact.VARIABLES, DELAY]}, got {vary!r}")
    if method not in METHODS:
        raise ConfigError(f"--method: must be one of {list(METHODS)}, got {method!r}")
    cfg = config_dict(config)
    if vary == DELAY:
        if method != "eigen":
            raise ConfigError(
                f"--vary {DELAY}: only --method eigen is supported, got {method!r} "
                f"(for the curve against delay see `orchestrator sweep`)"
            )
        return Boundary(max_delay_summary(cfg, on_step=on_verdict))
    if method == "distributed":
        return Boundary(distributed_summary(cfg, vary, on_run=on_verdict))
    return Boundary(boundary_summary(cfg, vary, method, on_verdict=on_verdict))
