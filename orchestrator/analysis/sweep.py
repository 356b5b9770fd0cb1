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
from typing import Any, Iterable, Mapping, Sequence

from orchestrator.analysis import scaling, stability
from orchestrator.config import ConfigError
from orchestrator.config.variant import variant
from peer.model.params import SCHEMES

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
    """One (delay, scheme): the boundary along ``vary`` [kg or N/m] and its ``case``.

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
    case: str
    note: str


def sweep_rows(
    cfg: Mapping[str, Any], delays_ms: Iterable[float], vary: str = "svo.mass_kg", schemes: Sequence[str] = SCHEMES
) -> list[SweepRow]:
    """The exact boundary along ``vary`` for every delay [ms] × scheme, delay outer."""
    if vary not in stability.VARIABLES:
        raise ConfigError(f"--vary: must be one of {list(stability.VARIABLES)}, got {vary!r}")
    rows = []
    for d in delays_ms:
        for scheme in schemes:
            c = variant(cfg, {"network.delay_ms": float(d), "scheme": scheme})
            steps = int(stability.link_delay_steps(c).max())
            if vary == "coordination.stiffness":
                value, case, _, note = scaling.stiffness_limit(c)
            else:
                b = stability.boundary(c, vary)
                value, note = b.value, b.note
                case = (
                    "bounded" if value is not None else ("stable_to_floor" if stability.is_stable(c) else "none_stable")
                )
            rows.append(SweepRow(float(d), steps, scheme, len(c["users"]), vary, value, case, note))
    return rows


def max_stable_delay_steps(cfg: Mapping[str, Any], max_steps: int = MAX_DELAY_SCAN_STEPS) -> tuple[int | None, int]:
    """(largest stable delay in steps before the first unstable one, or None if 1 step is unstable; steps scanned)."""
    rate = float(cfg["rate_hz"])
    last = None
    for d in range(1, max_steps + 1):
        if not stability.is_stable(variant(cfg, {"network.delay_ms": d * 1000.0 / rate})):
            return last, d
        last = d
    return last, max_steps
