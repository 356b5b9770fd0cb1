"""Coupler laws: the virtual coupler device↔copy and the coordination coupler copy↔peers.

Every function here uses only + - * / so that it runs unchanged on Python floats (one
site, in the peer's 1 kHz loop) and on numpy arrays of shape (N,) (all sites, in the
reference simulator), with bit-identical results: IEEE arithmetic is elementwise.
"""

from __future__ import annotations

from typing import Sequence


def virtual_coupler_force(stiffness, damping, x_device, v_device, x_copy, v_copy):
    """F_VC = K_VC (x - x_O) + B_VC (ẋ - ẋ_O)   [N], eqs. (7)-(9).

    Positive when the device is ahead of its copy: it pulls the copy forward and the device back.
    """
    return stiffness * (x_device - x_copy) + damping * (v_device - v_copy)


def neighbour_mean(values: Sequence):
    """Mean of the states received from the other sites, summed left to right in sender order.

    The order is fixed (ascending sender index) because floating-point addition is not
    associative: the peer process and the reference must add in the same order.
    ``values`` has N-1 entries, floats or arrays of one shape.
    """
    total = values[0]
    for value in values[1:]:
        total = total + value
    return total / len(values)


# What a site does with a neighbour state that is m < k steps old at update k (config network.stale):
# hold it (the paper's model), or extrapolate it by dead reckoning (as distributed virtual environments do).
STALE_POLICIES = ("hold", "extrapolate")


def dead_reckoned(x, v, lag_steps, timestep):
    """x + (lag · T) · v [m]: a neighbour's copy position predicted ``lag_steps`` updates on from its
    state (x [m], v [m/s]) by dead reckoning (IEEE 1278 DIS), velocity held.

    For a state of step m used in the update producing state k, lag = k − m (m = 0 for a neighbour
    not heard from yet: its initial state, at rest). Floats or arrays (lag an int or an int array),
    one expression: the peer and the reference compute it identically.
    """
    return x + (lag_steps * timestep) * v


def coordination_force(stiffness, damping, x_copy, v_copy, x_reference, v_reference):
    """F_T = g K_T (x_O - x_Od) + g B_T (ẋ_O - ẋ_Od)   [N], eqs. (10)-(12).

    ``stiffness`` and ``damping`` are already multiplied by the scheme's gain g
    (:func:`peer.params.coordination_gain`); ``x_reference``/``v_reference`` are the mean
    of the received peer copies, eqs. (13)-(15). With g = N-1 this equals the traditional
    sum over N-1 pairwise couplers.
    """
    return stiffness * (x_copy - x_reference) + damping * (v_copy - v_reference)
