"""The mean-coupled family: each SVO copy is pulled by one coordination coupler toward the mean of
the other copies it holds, with a gain g that depends on how many it holds.

    F_T = g K_T (x_O - x_Od) + g B_T (ẋ_O - ẋ_Od),   x_Od = mean of the received copies (eqs. 10-15)

``traditional`` (the paper's S_1N) couples each copy to every other one: N-1 couplers, whose sum
is g = N-1 times one coupler to their mean. ``averaged`` (S_2N) couples it once to that mean:
g = 1 whatever N. A message carries the sender's copy state (x_O, ẋ_O) to every other user.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar, Sequence

from haptic_coop.peer.model.couplers import neighbour_mean
from haptic_coop.peer.model.dynamics import SiteState, StepForces, step
from haptic_coop.peer.model.membership import join_state
from haptic_coop.peer.model.params import SiteParams


@dataclass(frozen=True)
class MeanCoupled:
    """One scheme of the family: its name in configs, the paper's symbol, a line on what it is,
    and its gain g(n) for a copy coupled to n >= 1 others."""

    name: str
    symbol: str  # the paper's name for it, S_1N or S_2N (N: the number of users)
    description: str
    gain: Callable[[int], float]
    # The update is elementwise (+ - * / only), so it steps every site at once on (N,) arrays too,
    # bit for bit as site by site (the reference's arrays backend).
    vectorized: ClassVar[bool] = True

    def coordination_gain(self, n_coupled: int) -> float:
        """g for a copy coupled to ``n_coupled`` other copies; 0 when it holds none (no force)."""
        if n_coupled <= 0:
            return 0.0
        return float(self.gain(n_coupled))

    def update(
        self, p: SiteParams, state: SiteState, xs: Sequence, vs: Sequence, drive, integrator: str
    ) -> tuple[SiteState, StepForces]:
        """One copy's update from the copies it holds, ``xs`` [m] and ``vs`` [m/s] in sender order
        (floats; or, for every site at once, (N-1, N) arrays): the coupler toward their mean
        (``p`` carries the gain for their count); with none held, no coordination force."""
        if len(xs):
            return step(p, state, neighbour_mean(xs), neighbour_mean(vs), drive, integrator)
        return step(p, state, state.x_copy, state.v_copy, drive, integrator)

    def join(self, x0_device: float, x0_copy: float, xs: Sequence[float], vs: Sequence[float]) -> SiteState:
        """A joiner's first state: its device at rest at ``x0_device``, its copy at the mean of the
        copies it holds (at rest at ``x0_copy``, svo.x0_m, if it holds none)."""
        return SiteState(*join_state(x0_device, xs, vs, x0_copy))
