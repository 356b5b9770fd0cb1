"""Stability boundaries against the network delay, both schemes: the pure part of ``orchestrator sweep``.

For every one-way delay ``network.delay_ms`` and scheme, the exact (eigenvalue) boundary
along svo.mass_kg (minimum stable SVO mass [kg] at the config's K_T) or
coordination.stiffness (maximum stable K_T [N/m] at the config's mass). A delay of d ms
is round(d·rate_hz/1000) steps (at least 1), as the shim schedules it. Per-link
``network.links`` delays, if any, are kept (they override the swept default).

:func:`max_stable_delay_steps`: the largest stable delay of a config, by scanning whole
delay steps 1, 2, … (stability in the delay need not be monotone; the first unstable step
ends the scan).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

from haptic_coop.orchestrator.analysis import scaling, stability
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model.params import human_indices
from haptic_coop.peer.model.schemes import names as scheme_names

MAX_DELAY_MS = 1000.0
MAX_DELAY_SCAN_STEPS = 500


def parse_delays(text: str) -> list[float]:
    """``"1:20"`` (1 ms steps, inclusive), ``"1:20:0.5"`` (given step) or ``"1,2,5"`` → sorted unique delays [ms]."""
    text = str(text).strip()
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            a, b, step = (parts + [1.0])[:3]
            if step <= 0 or b < a:
                raise ConfigError(f"--delays: range {text!r} is empty (need start <= end and step > 0)")
            count = int(round((b - a) / step)) + 1
            values = [round(a + i * step, 9) for i in range(count) if a + i * step <= b + 1e-9]
        else:
            values = [float(x) for x in text.split(",") if x.strip()]
    except ConfigError:
        raise
    except ValueError:
        raise ConfigError(
            f"--delays: expected 'a:b', 'a:b:step' or comma-separated milliseconds, got {text!r}"
        ) from None
    if not values:
        raise ConfigError(f"--delays: no delay given, got {text!r}")
    bad = [v for v in values if not 0 <= v <= MAX_DELAY_MS]
    if bad:
        raise ConfigError(f"--delays: every delay must be 0 … {MAX_DELAY_MS:g} ms, got {bad[0]:g}")
    return sorted(set(values))


@dataclass(frozen=True)
class SweepRow:
    """One (delay, scheme): the boundary along ``vary`` [kg or N/m] and its ``boundary_case``.

    Along coordination.stiffness the cases are orchestrator.analysis.scaling's (bounded,
    none_stable, stable_to_cap, only_zero). Along svo.mass_kg: ``bounded`` (a minimum
    stable mass exists), ``stable_to_floor`` (stable down to the scan's floor, 1e-9 kg:
    no minimum found) or ``none_stable`` (unstable up to the scan's ceiling, 1e6 kg).
    """

    delay_ms: float
    delay_steps: int
    scheme: str
    n: int
    vary: str
    boundary: float | None
    boundary_case: str  # the grid sweep's --boundary column has the same name
    note: str


def sweep_rows(
    cfg: Mapping[str, Any],
    delays_ms: Iterable[float],
    vary: str = "svo.mass_kg",
    schemes: Sequence[str] | None = None,
    on_row: Callable[[SweepRow], None] | None = None,
) -> list[SweepRow]:
    """The exact boundary along ``vary`` for every delay [ms] × scheme (default: every registered one),
    delay outer (``on_row``: progress)."""
    schemes = scheme_names() if schemes is None else schemes
    if vary not in stability.VARIABLES:
        raise ConfigError(f"--vary: must be one of {list(stability.VARIABLES)}, got {vary!r}")
    rows = []
    for d in delays_ms:
        for scheme in schemes:
            c = variant(cfg, {"network.delay_ms": float(d), "scheme": scheme})
            steps = stability.max_delay_steps(c)
            if vary != "svo.mass_kg":
                value, case, _, note = scaling.stiffness_limit(c, vary)
            else:
                b = stability.boundary(c, vary)
                value, note = b.value, b.note
                case = (
                    "bounded" if value is not None else ("stable_to_floor" if stability.is_stable(c) else "none_stable")
                )
            rows.append(SweepRow(float(d), steps, scheme, len(human_indices(c)), vary, value, case, note))
            if on_row is not None:
                on_row(rows[-1])
    return rows


def max_stable_delay_steps(
    cfg: Mapping[str, Any], max_steps: int = MAX_DELAY_SCAN_STEPS, on_step: Callable[[int], None] | None = None
) -> tuple[int | None, int]:
    """(largest stable delay in steps before the first unstable one, or None if 1 step is unstable; steps scanned).

    ``on_step(d)`` is called after each delay d [steps] is judged (progress)."""
    rate = float(cfg["rate_hz"])
    last = None
    for d in range(1, max_steps + 1):
        stable = stability.is_stable(variant(cfg, {"network.delay_ms": d * 1000.0 / rate}))
        if on_step is not None:
            on_step(d)
        if not stable:
            return last, d
        last = d
    return last, max_steps


# ---------------------------------------------------------------- a grid over any keys


def parse_spec(key: str, spec: str) -> list[Any]:
    """The values of ``--vary KEY=SPEC``: ``start:stop[:step]`` (inclusive, numbers; step 1 by default) or
    a comma-separated list, each value read as YAML like ``--set`` (so ``traditional,averaged`` and
    ``1,2.5`` both work)."""
    import yaml

    text = spec.strip()
    if not text:
        raise ConfigError(f"--vary {key}=: no values")
    parts = text.split(":")
    if len(parts) in (2, 3) and "," not in text:
        try:
            a, b, step = (float(x) for x in (parts + ["1"])[:3])
        except ValueError:
            raise ConfigError(f"--vary {key}={spec}: start:stop[:step] must be numbers") from None
        if step <= 0 or b < a:
            raise ConfigError(f"--vary {key}={spec}: empty range (need start <= stop and step > 0)")
        if len(parts) == 2 and not (a.is_integer() and b.is_integer()):  # step 1 would give 0.1:0.2 one point
            raise ConfigError(f"--vary {key}={spec}: a range of non-integers needs its step, start:stop:step")
        count = int(round((b - a) / step)) + 1
        values: list[Any] = [round(a + i * step, 12) for i in range(count) if a + i * step <= b * (1 + 1e-12) + 1e-12]
        integral = all(float(x).is_integer() for x in (a, step))
        return [int(v) if integral else v for v in values]
    try:
        return [yaml.safe_load(part) for part in text.split(",")]
    except yaml.YAMLError:
        raise ConfigError(f"--vary {key}={spec}: not a list of values") from None


def parse_varies(texts: Sequence[str]) -> list[tuple[str, list[Any]]]:
    """``["a.b=1,2", "c=0:1:0.5"]`` → [("a.b", [1, 2]), ("c", [0, 0.5, 1])]; a key given twice is an error."""
    out: list[tuple[str, list[Any]]] = []
    for text in texts:
        key, eq, spec = text.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ConfigError(
                f"--vary {text}: expected KEY=SPEC, e.g. network.delay_ms=1,2,5 or svo.mass_kg=0.05:0.2:0.05"
            )
        if any(k == key for k, _ in out):
            raise ConfigError(f"--vary {key}: given twice")
        out.append((key, parse_spec(key, spec)))
    return out


def grid_size(varies: Mapping[str, Sequence[Any]]) -> int:
    """The number of points of a grid: the product of the value counts."""
    import math

    return math.prod(len(v) for v in varies.values())


def grid(cfg: Mapping[str, Any], varies: Sequence[tuple[str, list[Any]]]) -> list[tuple[dict[str, Any], dict]]:
    """Every combination of the varied values (the first key outermost), each with its validated config.

    ConfigError naming the key if a value is not valid there (an unknown key, a value out of range).
    """
    import itertools

    points = []
    for combo in itertools.product(*(values for _, values in varies)):
        values = {key: value for (key, _), value in zip(varies, combo, strict=True)}
        try:
            points.append((values, variant(cfg, values)))
        except ConfigError as exc:
            shown = ", ".join(f"{k}={v}" for k, v in values.items())
            raise ConfigError(f"--vary ({shown}): {exc}") from None
    return points


def evaluate_eigen(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The exact verdict at one grid point: spectral radius ρ (free modes excluded), stable (ρ < 1 and
    not marginal), delay [steps]."""
    try:
        verdicts = stability.phase_verdicts(cfg)
    except ConfigError:  # too many states for a dense eigenvalue solve
        verdicts = None
    radii = [v["spectral_radius"] for v in verdicts or () if v["spectral_radius"] is not None]
    rho: float | None = None if verdicts is None else max(radii, default=0.0)
    return {
        "spectral_radius": rho,
        "stable": None if verdicts is None else all(v["stable"] for v in verdicts),
        "delay_steps": stability.max_delay_steps(cfg),
    }


def evaluate_simulate(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The reference simulation at one grid point: final copy positions [m], Δ final [m], stable (detector), ρ."""
    import numpy as np

    from haptic_coop.orchestrator.analysis.metrics import delta_live
    from haptic_coop.orchestrator.analysis.reference import simulate

    with np.errstate(over="ignore", invalid="ignore"):
        trace = simulate(cfg)
        live = trace.live[-1]
        d = float(delta_live(trace.x_copy[-1], trace.viewers[-1]))  # the users live at the end, as simulate and run
        stable = not stability.diverges(trace, against=stability.window_against(cfg, lockstep=True))
    return {
        **evaluate_eigen(cfg),
        "stable": stable,
        "delta_final_m": d if np.isfinite(d) else None,
        "positions_final_m": [float(x) if on else None for x, on in zip(trace.x_copy[-1], live, strict=True)],
    }


def evaluate_boundary(cfg: Mapping[str, Any], along: str) -> dict[str, Any]:
    """The exact boundary along ``along`` (stability.VARIABLES) at one grid point."""
    if along not in stability.VARIABLES:
        raise ConfigError(f"--boundary: must be one of {list(stability.VARIABLES)}, got {along!r}")
    if along != "svo.mass_kg":
        value, case, _, _ = scaling.stiffness_limit(cfg, along)
    else:
        value = stability.boundary(cfg, along).value
        case = "bounded" if value is not None else ("stable_to_floor" if stability.is_stable(cfg) else "none_stable")
    return {"boundary": value, "boundary_case": case}
