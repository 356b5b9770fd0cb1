"""The stability boundary found with real peer processes: bisection over lockstep runs.

``orchestrator stability CONFIG --vary svo.mass_kg|coordination.stiffness|coupling.stiffness --method distributed``.

Every verdict is one real run (orchestrator.engine.run.execute: N peer processes over
Zenoh, lockstep clock) of the :func:`orchestrator.analysis.stability.excited` config (distinct,
asymmetric device starts of ~1e-4 m, so no mode hides behind the users' symmetry), and
the verdict is :func:`orchestrator.stability.diverges` applied to the run's collected
trace. The search starts from the eigenvalue boundary: the bracket is its value ±5 %
(widened by another ±5 % at most :data:`MAX_WIDENINGS` times if a side disagrees), then bisected
geometrically until the (stable, unstable) bracket is narrower than 0.5 % relative.

Why short runs are decisive: at ±0.5 % of the boundary the spectral radius differs from 1
by ~0.01 (mass) or ~0.003 (stiffness), so a 1 000-step run grows or decays by e^3 … e^10;
measured with the reference simulator, 1 s runs still separate ±0.1 % at N = 3.
Overflow guard: non-finite states travel (the codec carries inf and NaN, and the reference
computes them too), but a run that overflows tells nothing more than one that grew by
10^150, so an *unstable* point is run for at most ``HEADROOM_DECADES / log10(ρ)`` steps
(ρ from the eigenvalues: this only shortens a run, the verdict still comes from the trace).

Every run must also equal the in-process reference (lockstep is deterministic):
``reference_max_error_m`` is checked against :data:`REFERENCE_TOLERANCE_M`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.bisection import bisect_geometric
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.variant import variant

BRACKET = 0.05  # initial half-width of the bracket around the eigen boundary (relative)
RESOLUTION = 0.005  # stop when (stable, unstable) is narrower than this (relative)
MAX_WIDENINGS = 3
HEADROOM_DECADES = 150.0  # an unstable run may grow the excitation by at most 10^150
MIN_STEPS = 200
REFERENCE_TOLERANCE_M = 1e-12
DEFAULT_DURATION_S = 1.0


class DistributedError(RuntimeError):
    """A run needed for a verdict failed (a peer died, the run stalled, the run ≠ reference)."""


@dataclass(frozen=True)
class RunVerdict:
    """One lockstep run of real peers at ``value`` of the varied parameter.

    stable: not diverges(trace); steps: updates run; reference_max_error_m: max |x_O(run) -
    x_O(reference)| [m]; wall_s: the run's wall time [s] (start → every peer done);
    spectral_radius: ρ from the eigenvalues, for the record only.
    """

    value: float
    stable: bool
    steps: int
    reference_max_error_m: float | None
    wall_s: float
    spectral_radius: float
    run_id: str = ""


Runner = Callable[[dict], Any]  # resolved config -> RunResult (summary dict, trace)


def _default_runner(cfg: dict):
    from haptic_coop.orchestrator.engine.run import execute

    return execute(cfg, join_timeout_s=60.0)


def safe_steps(cfg: Mapping[str, Any], n_steps: int) -> int:
    """``n_steps``, cut for an unstable ``cfg`` so the excitation grows by at most 10^HEADROOM_DECADES."""
    rho = stability.spectral_radius(cfg)
    if rho <= 1.0:
        return n_steps
    return max(MIN_STEPS, min(n_steps, int(HEADROOM_DECADES / math.log10(rho))))


def run_config(cfg: Mapping[str, Any], vary: str, value: float, duration_s: float) -> dict:
    """The config of one verdict run: ``vary`` = ``value``, excited, lockstep, ``duration_s`` [s] (overflow-guarded)."""
    # inputs held constant: stability does not depend on them, and the trace's test needs them constant
    c = stability.excited(stability.constant_inputs(variant(cfg, {vary: float(value)}, validate_result=False)))
    rate = float(c["rate_hz"])
    steps = safe_steps(c, max(MIN_STEPS, int(round(duration_s * rate))))
    return variant(c, {"clock": "lockstep", "duration_s": steps / rate})


def verdict(
    cfg: Mapping[str, Any],
    vary: str,
    value: float,
    duration_s: float = DEFAULT_DURATION_S,
    runner: Runner | None = None,
) -> RunVerdict:
    """Run the real peers once at ``value`` and judge the trace. Raises DistributedError if the run fails."""
    c = run_config(cfg, vary, value, duration_s)
    res = (runner or _default_runner)(c)
    s = res.summary
    if s.get("error") or s.get("interrupted") or res.trace is None:
        raise DistributedError(f"run at {vary}={value:.6g} failed: {s.get('error') or 'interrupted'}")
    err = s.get("reference_max_error_m")
    if err is None or not err <= REFERENCE_TOLERANCE_M:
        raise DistributedError(
            f"run at {vary}={value:.6g} differs from the reference by {err} m (> {REFERENCE_TOLERANCE_M:g})"
        )
    import numpy as np

    with np.errstate(over="ignore", invalid="ignore"):
        stable, _ = stability.trace_verdict(c, res.trace)  # from the last membership change on
    return RunVerdict(
        value=float(value),
        stable=stable,
        steps=int(s.get("steps") or 0),
        reference_max_error_m=err,
        wall_s=float(s.get("wall_s") or 0.0),
        spectral_radius=stability.spectral_radius(c),
        run_id=str(s.get("run_id", "")),
    )


@dataclass(frozen=True)
class DistributedBoundary:
    """The boundary along ``vary`` from real runs.

    value: the last stable value [kg or N/m] (None if no bracket was found, see ``note``);
    bracket: (stable, unstable) values; eigen_value: the eigenvalue boundary it started from;
    relative_difference: (value - eigen_value) / eigen_value; runs: every verdict, in order;
    wall_s: the whole search [s].
    """

    vary: str
    value: float | None
    stable_side: str
    bracket: tuple[float, float] | None
    eigen_value: float
    relative_difference: float | None
    resolution: float
    duration_s: float
    runs: list[RunVerdict] = field(default_factory=list)
    wall_s: float = 0.0
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["bracket"] = list(self.bracket) if self.bracket else None
        return d


def distributed_boundary(
    cfg: Mapping[str, Any],
    vary: str,
    duration_s: float = DEFAULT_DURATION_S,
    bracket: float = BRACKET,
    resolution: float = RESOLUTION,
    runner: Runner | None = None,
    on_run: Callable[[RunVerdict], None] | None = None,
) -> DistributedBoundary:
    """Bracket the eigen boundary ±``bracket`` with real lockstep runs, bisect below ``resolution`` (relative)."""
    if vary not in stability.VARIABLES:
        raise ConfigError(f"--vary: the distributed method supports {list(stability.VARIABLES)}, got {vary!r}")
    t0 = time.monotonic()
    eigen = stability.boundary(cfg, vary)
    side = stability.STABLE_SIDE[vary]
    if eigen.value is None:
        raise ConfigError(f"{vary}: no eigenvalue boundary to start from ({eigen.note})")
    e = eigen.value
    runs: list[RunVerdict] = []

    def judge(v: float) -> bool:
        r = verdict(cfg, vary, v, duration_s, runner)
        runs.append(r)
        if on_run:
            on_run(r)
        return r.stable

    # e(1 ± bracket), then widened ×(1 ± bracket): arithmetic, so the geometric bisection's
    # first midpoint is not the eigen value itself.
    up = 1.0 + bracket
    good = e * up if side == "above" else e * (1.0 - bracket)
    bad = e * (1.0 - bracket) if side == "above" else e * up
    note = ""
    for _ in range(MAX_WIDENINGS + 1):
        if judge(good):
            break
        good = good * up if side == "above" else good * (1.0 - bracket)
    else:
        note = f"no stable run within ×{up ** (MAX_WIDENINGS + 1):.3g} of the eigen boundary"
    if not note:
        for _ in range(MAX_WIDENINGS + 1):
            if not judge(bad):
                break
            bad = bad * (1.0 - bracket) if side == "above" else bad * up
        else:
            note = f"no unstable run within ×{up ** (MAX_WIDENINGS + 1):.3g} of the eigen boundary"
    if note:
        return DistributedBoundary(
            vary, None, side, None, e, None, resolution, duration_s, runs, time.monotonic() - t0, note
        )
    good, bad = bisect_geometric(good, bad, judge, resolution)
    return DistributedBoundary(
        vary, good, side, (good, bad), e, (good - e) / e, resolution, duration_s, runs, time.monotonic() - t0
    )


__all__ = [
    "DistributedBoundary",
    "DistributedError",
    "RunVerdict",
    "distributed_boundary",
    "run_config",
    "safe_steps",
    "verdict",
]
