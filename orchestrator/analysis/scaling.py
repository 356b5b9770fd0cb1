"""How the stability boundaries move with the number of users N: the pure per-N analysis.

For every N and coordination scheme the config's users are replaced by the paper's pattern
generalised to N (``users: {count: N, force_n, x0_m}``, see orchestrator.config.UserPattern:
+F / -X at even indices, the opposite push shared at odd ones), everything else kept, and
two exact (eigenvalue) boundaries are computed with :func:`orchestrator.stability.boundary`:

* ``min_mass_kg``: the smallest total SVO mass m_O [kg] that is stable at the config's
  coordination stiffness K_T; ``min_copy_mass_kg`` = m_O / N, the mass each site's copy
  has, which is what the paper's argument is about (the coupler gain at a site grows with
  N in the traditional scheme S_1N, so its copy must be heavier; with the averaged scheme
  S_2N the gain is 1 and the copy's minimum mass barely depends on N);
* ``max_stiffness_n_per_m``: the largest stable K_T [N/m] at the config's mass. Four cases
  are told apart in ``stiffness_case``:
    - ``"bounded"``: a finite maximum exists (the usual case);
    - ``"none_stable"``: the mass is unstable at every K_T, even K_T = 0 (checked
      explicitly): the coordination *damping* g·B_T on a light copy alone destabilises
      the forward-Euler loop, so no stiffness helps; the value is None;
    - ``"stable_to_cap"``: stable at every K_T up to the scan's ceiling
      (:data:`STIFFNESS_CAP_N_PER_M`); the value is the cap;
    - ``"only_zero"``: stable at K_T = 0 only; the value is 0.

Nothing here starts a process or mutates its input; ``cfg`` is a resolved config dict
(orchestrator.config.resolved).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Iterable, Mapping, Sequence

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.paper import PAPER_SCHEMES
from haptic_coop.orchestrator.config import ConfigError, UserPattern
from haptic_coop.orchestrator.config.schema import MAX_USERS
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model import schemes as registry
from haptic_coop.peer.model.params import coordination_gain

# The paper's comparison, scale's mass ratio: the traditional scheme's minimum mass over the averaged one's.
RATIO_SCHEMES = PAPER_SCHEMES
# The ceiling of stability.boundary's scan along coordination.stiffness [N/m].
STIFFNESS_CAP_N_PER_M = 1e12


# ---------------------------------------------------------------- configs for any N


def pattern_of(cfg: Mapping[str, Any]) -> tuple[float, float]:
    """(force_n [N], x0_m [m]) of the paper's pattern read off a config's first user (+F at -X).

    A first user without a constant force (a profile, a hand) gives the pattern's default push."""
    first = cfg["users"][0]
    force = first.get("force_n")
    return float(UserPattern.model_fields["force_n"].default if force is None else force), -float(first["x0_m"])


def config_for(
    cfg: Mapping[str, Any],
    n_users: int,
    scheme: str | None = None,
    force_n: float | None = None,
    x0_m: float | None = None,
) -> dict:
    """A resolved copy of ``cfg`` with N = ``n_users`` users in the paper's pattern, and ``scheme``.

    The pattern's push ``force_n`` [N] and start ``x0_m`` [m] default to the config's first
    user's (+F, -X). Per-user device/coupling overrides are dropped (every site equal).
    Raises ConfigError if the result is not a valid config (e.g. a network.links index ≥ N).
    """
    if scheme is not None:
        _check_scheme(scheme)
    f0, x0 = pattern_of(cfg)
    pattern = UserPattern(count=n_users, force_n=f0 if force_n is None else force_n, x0_m=x0 if x0_m is None else x0_m)
    changes: dict[str, Any] = {"users": pattern.model_dump()}
    if scheme is not None:
        changes["scheme"] = scheme
    return variant(cfg, changes)


# ---------------------------------------------------------------- one row per (N, scheme)


@dataclass(frozen=True)
class ScaleRow:
    """The exact boundaries of one (N, scheme).

    n: number of users; scheme: "traditional" (S_1N) or "averaged" (S_2N);
    coordination_gain: g, the multiplier of K_T and B_T at one site (N-1 or 1);
    min_mass_kg: smallest stable total SVO mass m_O at the config's K_T [kg] (None: no
        crossing within the scan, see ``mass_note``); min_copy_mass_kg = min_mass_kg / N [kg];
    mass_bracket: (stable, unstable) masses bounding the crossing [kg], relative width 1e-6;
    max_stiffness_n_per_m: largest stable K_T at the config's mass [N/m] (K_VC for a scheme
        whose ``stiffness_key`` says so: centralized), per ``stiffness_case`` (module
        docstring); stiffness_bracket: (stable, unstable) [N/m]; stiffness_key: which;
    config_mass_kg, config_stiffness_n_per_m: the fixed values used;
    spectral_radius: ρ at the config point (translation mode excluded); stable: ρ < 1;
    delay_steps: the longest link delay in steps.
    """

    n: int
    scheme: str
    coordination_gain: float
    min_mass_kg: float | None
    min_copy_mass_kg: float | None
    mass_bracket: tuple[float, float] | None
    mass_note: str
    max_stiffness_n_per_m: float | None
    stiffness_case: str
    stiffness_bracket: tuple[float, float] | None
    stiffness_note: str
    config_mass_kg: float
    config_stiffness_n_per_m: float
    spectral_radius: float
    stable: bool
    delay_steps: int
    stiffness_key: str = "coordination.stiffness"

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("mass_bracket", "stiffness_bracket"):
            d[k] = list(d[k]) if d[k] is not None else None
        return d


def stiffness_limit(
    cfg: Mapping[str, Any], key: str | None = None
) -> tuple[float | None, str, tuple[float, float] | None, str]:
    """(max K [N/m] or None, case, bracket, note) at the config's mass, K the stiffness at ``key``:
    by default the scheme's (K_T, or K_VC for centralized: stability.stiffness_key); cases in the
    module docstring."""
    key = key or stability.stiffness_key(cfg)
    symbol = "K_VC" if key == "coupling.stiffness" else "K_T"
    b = stability.boundary(cfg, key)
    if b.value is not None:
        return b.value, "bounded", b.bracket, b.note
    if stability.is_stable(cfg):
        return (
            STIFFNESS_CAP_N_PER_M,
            "stable_to_cap",
            None,
            f"stable at every {symbol} from the config's up to the cap {STIFFNESS_CAP_N_PER_M:g} N/m",
        )
    if stability.is_stable(variant(cfg, {key: 0.0}, validate_result=False)):
        return 0.0, "only_zero", None, f"stable at {symbol} = 0 only"
    return (
        None,
        "none_stable",
        None,
        (f"unstable at every {symbol}, {symbol} = 0 included: the coupler's damping destabilises the loop by itself"),
    )


def scale_row(cfg: Mapping[str, Any], n_users: int, scheme: str) -> ScaleRow:
    """The exact boundaries of the config with ``n_users`` users in the paper's pattern under ``scheme``."""
    c = config_for(cfg, n_users, scheme)
    mass = stability.boundary(c, "svo.mass_kg")
    k_max, case, k_bracket, k_note = stiffness_limit(c)
    return ScaleRow(
        n=n_users,
        scheme=scheme,
        coordination_gain=coordination_gain(scheme, n_users),
        min_mass_kg=mass.value,
        min_copy_mass_kg=None if mass.value is None else stability.copy_mass(c, [0] * n_users, mass.value),
        mass_bracket=mass.bracket,
        mass_note=mass.note,
        max_stiffness_n_per_m=k_max,
        stiffness_case=case,
        stiffness_bracket=k_bracket,
        stiffness_note=k_note,
        config_mass_kg=float(c["svo"]["mass_kg"]),
        config_stiffness_n_per_m=float(c[stability.stiffness_key(c).split(".")[0]]["stiffness"]),
        stiffness_key=stability.stiffness_key(c),
        spectral_radius=stability.spectral_radius(c),
        stable=stability.is_stable(c),
        delay_steps=stability.max_delay_steps(c),
    )


def scale_rows(cfg: Mapping[str, Any], ns: Iterable[int], schemes: Iterable[str] | None = None) -> list[ScaleRow]:
    """One :class:`ScaleRow` per (N, scheme), N outer, schemes in the given order (default: every registered one)."""
    chosen = list(registry.names() if schemes is None else schemes)
    return [scale_row(cfg, n, s) for n in ns for s in chosen]


def ratio_key() -> str:
    """scale's JSON key of :func:`mass_ratios`: ``mass_ratio_traditional_over_averaged``."""
    numerator, denominator = RATIO_SCHEMES
    return f"mass_ratio_{numerator}_over_{denominator}"


def mass_ratios(rows: Sequence[ScaleRow]) -> dict[int, float | None]:
    """N → min_mass / min_mass of the paper's two schemes (:data:`RATIO_SCHEMES`, the same ratio for
    the copies); None if either is missing."""
    by = {(r.n, r.scheme): r.min_mass_kg for r in rows}
    numerator, denominator = RATIO_SCHEMES
    out: dict[int, float | None] = {}
    for n in sorted({r.n for r in rows}):
        t, a = by.get((n, numerator)), by.get((n, denominator))
        out[n] = t / a if t and a else None
    return out


# ---------------------------------------------------------------- command-line values


def parse_n_values(text: str) -> list[int]:
    """``"2,3,4,8,16"`` or ``"2:8"`` (inclusive range) or a mix → sorted unique N, each 2 … 256.

    ConfigError otherwise."""
    values: set[int] = set()
    parts = [p.strip() for p in str(text).split(",")]
    if not any(parts):
        raise ConfigError("--n: expected comma-separated numbers of users, e.g. 2,3,4,8,16, got ''")
    for part in parts:
        try:
            if ":" in part:
                a, b = (int(x) for x in part.split(":"))
                if b < a:
                    raise ConfigError(f"--n: range {part!r} is empty (end < start)")
                values.update(range(a, b + 1))
            else:
                values.add(int(part))
        except ConfigError:
            raise
        except ValueError:
            raise ConfigError(f"--n: expected integers (e.g. 2,3,4,8,16 or 2:8), got {part!r}") from None
    bad = sorted(v for v in values if not 2 <= v <= MAX_USERS)
    if bad:
        raise ConfigError(f"--n: every N must be 2 … {MAX_USERS}, got {bad[0]}")
    return sorted(values)


def _check_scheme(name: str) -> str:
    try:
        registry.get(name)
    except registry.SchemeError as exc:
        raise ConfigError(f"--schemes: {exc.problem}") from None
    return name


def parse_schemes(text: str | None) -> list[str]:
    """``"traditional,averaged"`` → that list, in order, unique; None: every built-in and installed
    scheme. Each is what a config's ``scheme`` may be (peer.model.schemes); ConfigError otherwise."""
    if text is None:
        return list(registry.names())
    out: list[str] = []
    for part in (p.strip() for p in str(text).split(",")):
        if _check_scheme(part) not in out:
            out.append(part)
    return out


__all__ = [
    "STIFFNESS_CAP_N_PER_M",
    "ScaleRow",
    "config_for",
    "mass_ratios",
    "ratio_key",
    "parse_n_values",
    "parse_schemes",
    "pattern_of",
    "scale_row",
    "scale_rows",
    "stiffness_limit",
]
