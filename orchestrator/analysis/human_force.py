"""The human force a recorded device motion implies: a recorded hand as a force, not a position.

Replaying a device's positions (peer.device.replay) makes the hand infinitely stiff. The better
defined input for a hand that should react is the force it applied, which the device equation
(eq. 1, m_HD ẍ_HD + b_HD ẋ_HD = F_h − F_VC) gives from the recorded motion and the recorded
coupler force: F_h = m_HD ẍ_HD + b_HD ẋ_HD + F_VC, per update, by the same explicit-Euler
difference the model steps with. Played as a ``force`` profile (``kind: csv``) on the model's
device, it drives every scheme and network condition with that hand's force.

Exact for a run whose user had the model's device (the model's own F_h, to rounding: the test);
for a real device it needs the device's m_HD and b_HD (default: the config's), and it
differentiates a measured velocity once, which amplifies the sensor's noise.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from haptic_coop.orchestrator.analysis.reference import Trace
from haptic_coop.peer.model.params import DEVICE_MODEL, device_driver, site_params, users_of

__all__ = ["estimated_human_force"]


def estimated_human_force(
    cfg: Mapping[str, Any], trace: Trace, user: int, *, mass_kg: float | None = None, damping: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, F_h) of ``user``'s updates: t_s the updates' start times (k − 1)/rate_hz [s], F_h [N].

    ``mass_kg``, ``damping``: the device's m_HD [kg] and b_HD [N·s/m] (default: the config's for
    that user). A model device's row k is the state after update k (F_h of updates 1 … n); a read
    device's row k is what update k read (updates 1 … n − 1: the last has no next reading)."""
    p = site_params(cfg, user)
    m = p.device_mass if mass_kg is None else float(mass_kg)
    b = p.device_damping if damping is None else float(damping)
    period = 1.0 / float(cfg["rate_hz"])
    v, f_vc = trace.v_device[:, user], trace.f_coupling[:, user]
    if device_driver(users_of(cfg)[user]) == DEVICE_MODEL:
        before, after, force = v[:-1], v[1:], f_vc[1:]  # update k: from row k - 1 to row k, its F_VC in row k
    else:
        before, after, force = v[1:-1], v[2:], f_vc[1:-1]  # update k read row k; the next read is row k + 1
    f_h = m * (after - before) / period + b * before + force
    return np.arange(len(f_h)) * period, f_h
