"""``averaged`` (the paper's S_2N, its proposal): every copy coupled once, with gain K_T, B_T, to the
mean of the other copies, whatever their number."""

from __future__ import annotations

from haptic_coop.peer.model.schemes.mean import MeanCoupled

SCHEME = MeanCoupled(
    name="averaged",
    symbol="S_2N",
    description="each copy coupled once to the average of the others (gain independent of N)",
    gain=lambda n_coupled: 1.0,
)
