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
