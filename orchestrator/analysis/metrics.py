"""Run metrics: position coherence Δ (eq. 16). The divergence detector is orchestrator.stability.diverges."""

from __future__ import annotations

import numpy as np


def delta(x_copy: np.ndarray) -> np.ndarray:
    """Position coherence Δ = sqrt(1/N Σ (x_Oi - x̄_O)²), eq. (16)   [m].

    ``x_copy``: (..., N) copy positions; returns shape (...) — Δ(t) for a (steps, N) trace.
    The population standard deviation (1/N, not 1/(N-1)), as the paper defines it.
    """
    x = np.asarray(x_copy, dtype=float)
    return np.sqrt(np.mean((x - x.mean(axis=-1, keepdims=True)) ** 2, axis=-1))


def delta_live(x_copy: np.ndarray, live: np.ndarray) -> np.ndarray:
    """Δ over the live copies only (``live``: bool, the shape of ``x_copy``) [m]; NaN where none is live.

    With users joining and leaving, eq. (16) is taken over the copies that exist at each row; where
    they are all equal it is 0.
    """
    x = np.asarray(x_copy, dtype=float)
    live = np.asarray(live, dtype=bool)
    count = live.sum(axis=-1)
    mean, equal = live_mean(x, live)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.where(live, (x - mean[..., None]) ** 2, 0.0).sum(axis=-1) / count
    return np.where(count > 0, np.where(equal, 0.0, np.sqrt(var)), np.nan)


def live_mean(x_copy: np.ndarray, live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the mean of the live copies, whether they are all equal), each of shape (...) for (..., N)
    arrays; NaN mean where none is live. Identical copies (a server's views at equal delays) are
    told apart from the mean, which can round off them: their spread is 0 exactly."""
    x = np.asarray(x_copy, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(live, x, 0.0).sum(axis=-1) / live.sum(axis=-1)
    equal = np.where(live, x, np.inf).min(axis=-1) == np.where(live, x, -np.inf).max(axis=-1)
    return mean, equal
