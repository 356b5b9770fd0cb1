"""Pre-flight: the exact verdict on a config before any process is launched for it.

``run`` refuses an unstable config (its copies would diverge: the run could only show overflow),
naming the spectral radius and the boundary along the key nearest to the config: of the keys a
boundary can be searched along (orchestrator.analysis.stability.VARIABLES), the one whose boundary
lies the smallest factor from the config's value, i.e. the smallest change that makes the config
stable. The verdict is the same exact one as ``orchestrator stability`` (every membership phase).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping

from haptic_coop.orchestrator.analysis import stability as exact
from haptic_coop.orchestrator.config import ConfigError

__all__ = ["Preflight", "preflight"]


@dataclass(frozen=True)
class Preflight:
    """The exact verdict on a config, and for an unstable one the nearest way back.

    stable: every membership phase's loop decays (``None``: the analysis could not take the config,
        ``note`` says why; the run is not refused for it).
    spectral_radius: ρ of the worst phase (None when stable: not computed, or when not analysed).
    key, boundary, config_value, stable_side: the nearest boundary (unstable configs; None if no
        key has one within its scan).
    wall_s: the analysis's time [s].
    """

    stable: bool | None
    spectral_radius: float | None = None
    key: str | None = None
    boundary: float | None = None
    config_value: float | None = None
    stable_side: str | None = None
    wall_s: float = 0.0
    note: str = ""

    def line(self) -> str:
        """One line for a refusal: the verdict, ρ and the nearest boundary."""
        rho = "" if self.spectral_radius is None else f" (ρ = {self.spectral_radius:.6g}, exact)"
        if self.key is None or self.boundary is None or self.config_value is None:
            where = "no key has a stable value within the boundary search's range"
        else:
            unit = exact.UNITS[self.key]
            side = "at least" if self.stable_side == "above" else "at most"
            where = (
                f"{self.key} = {self.config_value:.6g} {unit} must be {side} {self.boundary:.6g} {unit} "
                f"(the nearest boundary)"
            )
        return f"the config is unstable{rho}: {where}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "key": self.key,
            "boundary": self.boundary,
            "config_value": self.config_value,
            "stable_side": self.stable_side,
            "wall_s": self.wall_s,
            "note": self.note,
        }


def preflight(cfg: Mapping[str, Any]) -> Preflight:
    """The exact verdict on ``cfg`` (a resolved config); if unstable, its ρ and the nearest boundary."""
    start = time.perf_counter()
    try:
        if exact.is_stable(cfg):
            return Preflight(True, wall_s=time.perf_counter() - start)
        rho = exact.spectral_radius(cfg)
    except ConfigError as exc:  # too large for the exact analysis here: nothing to refuse on
        return Preflight(None, wall_s=time.perf_counter() - start, note=str(exc))
    best: tuple[float, exact.Boundary, float] | None = None
    for key in exact.VARIABLES:
        section, name = key.split(".")
        value = float(cfg[section][name])
        if value <= 0.0:
            continue
        b = exact.boundary(cfg, key)
        if b.value is None or b.value <= 0.0:
            continue
        distance = abs(math.log(b.value / value))
        if best is None or distance < best[0]:
            best = (distance, b, value)
    wall = time.perf_counter() - start
    if best is None:
        return Preflight(False, rho, wall_s=wall)
    _, b, value = best
    return Preflight(False, rho, b.vary, b.value, value, b.stable_side, wall)
