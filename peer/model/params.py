"""Physical parameters of one user site, resolved from a validated config.

The config reaches this module as a plain dict (``Config.model_dump()`` in the
orchestrator, JSON in a peer process), so the peer never imports the orchestrator's
validation layer. Units are SI throughout: kg, N/m, N·s/m, N, m, s.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

SCHEMES = ("traditional", "averaged")
# How a site's updates are paced: the process's business, listed here with the config's other enumerations.
CLOCKS = ("realtime", "lockstep")


@dataclass(frozen=True, slots=True)
class SiteParams:
    """Everything one site's step needs; fields are floats, or arrays of shape (N,) when stacked.

    The coordination gains are already scaled by the scheme (see :func:`coordination_gain`),
    so the step code has one coupler law for both schemes.
    """

    device_mass: float  # m_HD   [kg]
    device_damping: float  # b_HD   [N·s/m]
    copy_mass: float  # m_Oi = m_O / N   [kg]
    svo_damping: float  # b_Oi = b_O (inherited by every copy)   [N·s/m]
    coupling_stiffness: float  # K_VC   [N/m]
    coupling_damping: float  # B_VC   [N·s/m]
    coordination_stiffness: float  # g·K_T  [N/m], g from the scheme
    coordination_damping: float  # g·B_T  [N·s/m]
    force: float  # F_h, the user's constant push   [N]
    timestep: float  # T = 1 / rate_hz   [s]


def coordination_gain(scheme: str, n_users: int) -> float:
    """Gain multiplier g of the coordination coupler at one site.

    traditional (S_1N): N-1 couplers, F_T = Σ_j [K_T (x_i - x_j) + B_T (v_i - v_j)]
        = (N-1) [K_T (x_i - x̄_others) + B_T (v_i - v̄_others)], so g = N - 1;
    averaged (S_2N): one coupler to the mean of the others, g = 1, whatever N.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if n_users < 2:
        raise ValueError(f"need at least 2 users, got {n_users}")
    return float(n_users - 1) if scheme == "traditional" else 1.0


def n_steps(cfg: Mapping[str, Any]) -> int:
    """Number of updates in a run: round(duration_s · rate_hz). States are 0 … n_steps."""
    return int(round(float(cfg["duration_s"]) * float(cfg["rate_hz"])))


def users_of(cfg: Mapping[str, Any]) -> list[dict]:
    """The explicit per-user list of a resolved config (``users`` is always a list there)."""
    return list(cfg["users"])


def site_params(cfg: Mapping[str, Any], index: int) -> SiteParams:
    """Parameters of site ``index`` (0-based) from a resolved config dict.

    Per-user ``device`` / ``coupling`` entries override the config-wide defaults.
    """
    users = users_of(cfg)
    n = len(users)
    user = users[index]
    device = {**cfg["device"], **(user.get("device") or {})}
    coupling = {**cfg["coupling"], **(user.get("coupling") or {})}
    g = coordination_gain(cfg["scheme"], n)
    return SiteParams(
        device_mass=float(device["mass_kg"]),
        device_damping=float(device["damping"]),
        copy_mass=float(cfg["svo"]["mass_kg"]) / n,
        svo_damping=float(cfg["svo"]["damping"]),
        coupling_stiffness=float(coupling["stiffness"]),
        coupling_damping=float(coupling["damping"]),
        coordination_stiffness=g * float(cfg["coordination"]["stiffness"]),
        coordination_damping=g * float(cfg["coordination"]["damping"]),
        force=float(user["force_n"]),
        timestep=1.0 / float(cfg["rate_hz"]),
    )


def stacked_params(cfg: Mapping[str, Any]) -> SiteParams:
    """All sites' parameters at once: every field an array of shape (N,)."""
    sites = [site_params(cfg, i) for i in range(len(users_of(cfg)))]
    arrays = {f.name: np.array([getattr(s, f.name) for s in sites]) for f in fields(SiteParams)}
    return SiteParams(**arrays)  # type: ignore[arg-type]  # the fields are arrays when stacked (class docstring)


def initial_state(cfg: Mapping[str, Any], index: int) -> tuple[float, float, float, float]:
    """(x_HD, ẋ_HD, x_O, ẋ_O) of site ``index`` at step 0: device at the user's x0_m, copy at svo.x0_m, all at rest."""
    user = users_of(cfg)[index]
    return float(user["x0_m"]), 0.0, float(cfg["svo"].get("x0_m", 0.0)), 0.0
