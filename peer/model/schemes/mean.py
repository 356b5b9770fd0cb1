"""The mean-coupled family: each SVO copy is pulled by one coordination coupler toward the mean of
the other copies it holds, with a gain g that depends on how many it holds.

    F_T = g K_T (x_O - x_Od) + g B_T (ẋ_O - ẋ_Od),   x_Od = mean of the received copies (eqs. 10-15)

``traditional`` (the paper's S_1N) couples each copy to every other one: N-1 couplers, whose sum
is g = N-1 times one coupler to their mean. ``averaged`` (S_2N) couples it once to that mean:
g = 1 whatever N. A message carries the sender's copy state (x_O, ẋ_O) to every other user.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class MeanCoupled:
    """One scheme of the family: its name in configs, the paper's symbol, a line on what it is,
    and its gain g(n) for a copy coupled to n >= 1 others."""

    name: str
    symbol: str  # the paper's name for it, S_1N or S_2N (N: the number of users)
    description: str
    gain: Callable[[int], float]

    def coordination_gain(self, n_coupled: int) -> float:
        """g for a copy coupled to ``n_coupled`` other copies; 0 when it holds none (no force)."""
        if n_coupled <= 0:
            return 0.0
        return float(self.gain(n_coupled))
