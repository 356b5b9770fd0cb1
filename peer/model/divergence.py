"""When a site has diverged: a position left the range any haptic workspace has.

An unstable loop grows geometrically (ρ per step) until IEEE floats overflow: inf, then NaN,
and every number after that is noise. A position past :data:`DIVERGED_M` is already a million
times any workspace (a device moves centimetres), so the run is stopped there as diverged, at
a step both the peer and the reference name the same way (the rule is one comparison of the
state the model computed, and the model is the same code on both sides). 10⁶ m keeps every
derived number finite (Δ squares it: 10¹²; a velocity is at most ρ · 10⁶ m per step), so a
diverged run's tables and figures show numbers, not overflow.
"""

from __future__ import annotations

import numpy as np

DIVERGED_M = 1e6  # |x_HD| or |x_O| beyond this [m], or not finite: diverged

__all__ = ["DIVERGED_M", "beyond", "diverged", "first_divergence"]


def diverged(x_device: float, x_copy: float) -> bool:
    """Whether one site's state (x_HD, x_O [m], floats) has diverged; NaN has (no comparison holds)."""
    return not (-DIVERGED_M < x_device < DIVERGED_M and -DIVERGED_M < x_copy < DIVERGED_M)


def beyond(x_device: np.ndarray, x_copy: np.ndarray) -> np.ndarray:
    """:func:`diverged` elementwise over arrays of any one shape (bool, that shape)."""
    with np.errstate(invalid="ignore"):
        return ~((np.abs(x_device) < DIVERGED_M) & (np.abs(x_copy) < DIVERGED_M))


def first_divergence(x_device: np.ndarray, x_copy: np.ndarray, live: np.ndarray) -> int | None:
    """The first step (row) at which a live site's state has diverged, or None.

    ``x_device``, ``x_copy``: (rows, N) [m]; ``live``: (rows, N) bool, the sites holding a state."""
    rows = np.flatnonzero((live & beyond(x_device, x_copy)).any(axis=1))
    return int(rows[0]) if rows.size else None
