"""Geometric bisection of a stability bracket: the one search loop every boundary uses."""

from __future__ import annotations

import math
from typing import Callable


def bisect_geometric(
    good: float, bad: float, stable: Callable[[float], bool], resolution: float
) -> tuple[float, float]:
    """Narrow the bracket (``good`` stable, ``bad`` unstable; both > 0) by geometric midpoints
    √(good·bad) until |good − bad| ≤ ``resolution`` · max(good, bad). Returns (good, bad).

    Geometric, because the parameters searched (a mass, a stiffness) span decades and the
    loop gain depends on their ratios.
    """
    if good <= 0 or bad <= 0:
        raise ValueError(f"a geometric bracket needs positive ends, got ({good}, {bad})")
    while abs(good - bad) > resolution * max(good, bad):
        mid = math.sqrt(good * bad)
        if stable(mid):
            good = mid
        else:
            bad = mid
    return good, bad
