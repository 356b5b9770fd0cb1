"""``traditional`` (the paper's S_1N): every copy coupled to every other copy, N-1 couplers of
gain K_T, B_T each, which is one coupler of gain (N-1)·K_T, (N-1)·B_T to the mean of the others."""

from __future__ import annotations

from haptic_coop.peer.model.schemes.mean import MeanCoupled

SCHEME = MeanCoupled(
    name="traditional",
    symbol="S_1N",
    description="each copy coupled to every other copy (gain grows with N)",
    gain=lambda n_coupled: float(n_coupled),
)
