"""One time step of a user site: haptic device and SVO copy, explicit (forward) Euler.

Device (eqs. 1-3):  F_h - F_VC = m_HD ẍ + b_HD ẋ
Copy   (eqs. 4-6):  F_VC - F_T = m_Oi ẍ_O + b_O ẋ_O
Hand (a user modelled as a spring-damper pulling the device toward a target x_t):
                    F_h = K_h (x_t - x_HD) - B_h ẋ_HD

Arguments are floats (one site) or arrays of shape (N,) (all sites); see peer.couplers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from haptic_coop.peer.model.couplers import coordination_force, virtual_coupler_force
from haptic_coop.peer.model.params import SiteParams

INTEGRATORS = ("forward_euler", "semi_implicit_euler")


class SiteState(NamedTuple):
    """State of one site (or of all sites, field-wise arrays of shape (N,))."""

    x_device: float  # x_HD   [m]
    v_device: float  # ẋ_HD   [m/s]
    x_copy: float  # x_O    [m]
    v_copy: float  # ẋ_O    [m/s]


class StepForces(NamedTuple):
    """Forces applied during one update   [N]."""

    coupling: float  # F_VC
    coordination: float  # F_T
    human: float  # F_h, the user's force on the device (a hand's spring-damper force, or the profile's)


def human_force(p: SiteParams, s: SiteState, drive):
    """F_h [N]: ``drive`` itself for a force user; K_h (x_t − x_HD) − B_h ẋ_HD for a hand (``drive`` = x_t [m])."""
    hand = p.hand
    if hand is False:
        return drive
    f_hand = p.hand_stiffness * (drive - s.x_device) - p.hand_damping * s.v_device
    if hand is True:
        return f_hand
    # Stacked sites, some hands and some not: pick per site (a selection, so bit for bit each site's own value).
    return np.where(hand, f_hand, drive)


def step(
    p: SiteParams, s: SiteState, x_reference, v_reference, drive, integrator: str = "forward_euler"
) -> tuple[SiteState, StepForces]:
    """Advance one site by T = p.timestep.

    ``x_reference``, ``v_reference``: mean of the peer copies usable at this update
    (x_Od, ẋ_Od of eqs. 13-15, from :func:`peer.couplers.neighbour_mean`).
    ``drive``: the user's input at this update's time (peer.model.profiles): the force F_h [N],
    or for a hand (``p.hand``) its target x_t [m].
    Returns the new state and the forces that produced it.

    forward_euler (default, reproduces the paper): positions and velocities both advance
    from the old state. semi_implicit_euler: velocities first, positions from the new
    velocities (symplectic; offered for comparison).
    """
    f_vc = virtual_coupler_force(p.coupling_stiffness, p.coupling_damping, s.x_device, s.v_device, s.x_copy, s.v_copy)
    f_t = coordination_force(
        p.coordination_stiffness, p.coordination_damping, s.x_copy, s.v_copy, x_reference, v_reference
    )
    f_h = drive if p.hand is False else human_force(p, s, drive)
    a_device = (f_h - f_vc - p.device_damping * s.v_device) / p.device_mass
    a_copy = (f_vc - f_t - p.svo_damping * s.v_copy) / p.copy_mass
    v_device = s.v_device + p.timestep * a_device
    v_copy = s.v_copy + p.timestep * a_copy
    if integrator == "forward_euler":
        x_device = s.x_device + p.timestep * s.v_device
        x_copy = s.x_copy + p.timestep * s.v_copy
    elif integrator == "semi_implicit_euler":
        x_device = s.x_device + p.timestep * v_device
        x_copy = s.x_copy + p.timestep * v_copy
    else:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    return SiteState(x_device, v_device, x_copy, v_copy), StepForces(f_vc, f_t, f_h)
