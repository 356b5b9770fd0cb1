"""Experiment configs: YAML in, validated, resolved to one plain dict.

Every key is documented in configs/README.md; the paper's symbol stands beside each field.
Errors are raised as :class:`ConfigError` with one line naming the key path, e.g.
``svo.mass_kg: must be > 0, got -1``. Unknown keys are errors: a typo must never be
silently ignored.
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator, model_validator


def _not_bool(value):
    # YAML reads yes/no/true/false as booleans, and pydantic would take True as 1: a number
    # key set to "yes" is a mistake, not 1.
    if isinstance(value, bool):
        raise ValueError(f"must be a number, got {value!r}")
    return value


_NoBool = BeforeValidator(_not_bool)
Positive = Annotated[float, _NoBool, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, _NoBool, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, _NoBool, Field(allow_inf_nan=False)]
Percent = Annotated[float, _NoBool, Field(ge=0, le=100, allow_inf_nan=False)]
Index = Annotated[int, _NoBool, Field(ge=0)]


class ConfigError(ValueError):
    """A config that cannot be used; ``str(err)`` is one line: ``key.path: problem``."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False, frozen=False)


class SvoConfig(_Strict):
    mass_kg: Positive = 0.15        # m_O, total mass of the shared virtual object, split equally over N copies
    damping: NonNegative = 5.0      # b_O [N·s/m], inherited by every copy
    x0_m: Finite = 0.0              # initial position of every copy


class CoordinationConfig(_Strict):
    stiffness: NonNegative = 2000.0  # K_T [N/m]
    damping: NonNegative = 30.0      # B_T [N·s/m]


class DeviceConfig(_Strict):
    mass_kg: Positive = 0.5          # m_HD
    damping: NonNegative = 5.0       # b_HD [N·s/m]


class CouplingConfig(_Strict):
    stiffness: NonNegative = 2000.0  # K_VC [N/m]
    damping: NonNegative = 3.0       # B_VC [N·s/m]


class DeviceOverride(_Strict):
    mass_kg: Positive | None = None
    damping: NonNegative | None = None


class CouplingOverride(_Strict):
    stiffness: NonNegative | None = None
    damping: NonNegative | None = None


class UserConfig(_Strict):
    force_n: Finite                  # F_h [N], constant push of this user
    x0_m: Finite = 0.0               # initial device position x_HD(0) [m]
    device: DeviceOverride | None = None
    coupling: CouplingOverride | None = None


class UserPattern(_Strict):
    """``users: {count: N, force_n: F, x0_m: X}``: the paper's pattern generalised to N.

    Users at even indices push +F and start at -X; users at odd indices share the opposite
    push equally, so the forces sum to zero (N = 3 gives the paper's 5, -10, 5 N and
    -0.15, 0.15, -0.15 m). N = 2 gives +F, -F.
    """

    count: Annotated[int, _NoBool, Field(ge=2, le=256)]
    force_n: Finite = 5.0
    x0_m: Finite = 0.15

    def expand(self) -> list[UserConfig]:
        n_push = (self.count + 1) // 2
        n_pull = self.count // 2
        pull = -self.force_n * n_push / n_pull
        return [UserConfig(force_n=self.force_n if i % 2 == 0 else pull,
                           x0_m=-self.x0_m if i % 2 == 0 else self.x0_m)
                for i in range(self.count)]


class GilbertElliott(_Strict):
    """netem ``loss gemodel p r 1-h 1-k``, all in percent."""

    p: Percent                       # good → bad transition probability
    r: Percent = 100.0               # bad → good transition probability
    one_minus_h: Percent = 100.0     # loss probability in the bad state (1-h)
    one_minus_k: Percent = 0.0       # loss probability in the good state (1-k)


class LinkConditions(_Strict):
    """Conditions of a directed link, as tc-netem gives them. Every field optional: unset inherits."""

    delay_ms: NonNegative | None = None
    jitter_ms: NonNegative | None = None
    jitter_distribution: Literal["uniform", "normal", "pareto", "paretonormal"] | None = None
    jitter_correlation: Percent | None = None
    loss: Percent | None = None
    loss_correlation: Percent | None = None
    gemodel: GilbertElliott | None = None
    duplicate: Percent | None = None


class LinkOverride(LinkConditions):
    src: Index                       # sender index
    dst: Index                       # receiver index


class ScheduleEntry(LinkConditions):
    """From ``start_s`` (until ``end_s``, or the end), the given conditions replace the link's.

    ``src``/``dst`` restrict it to links from / to one peer; unset means every link.
    """

    start_s: NonNegative
    end_s: NonNegative | None = None
    src: Index | None = None
    dst: Index | None = None

    @model_validator(mode="after")
    def _ordered(self):
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s must be > start_s ({self.start_s}), got {self.end_s}")
        return self


class NetworkConfig(_Strict):
    """Defaults for every directed link i→j; ``links`` and ``schedule`` refine them."""

    delay_ms: NonNegative = 1.0      # T_d, one-way delay
    jitter_ms: NonNegative = 0.0
    jitter_distribution: Literal["uniform", "normal", "pareto", "paretonormal"] = "uniform"
    jitter_correlation: Percent = 0.0
    loss: Percent = 0.0              # percent, as netem `loss random`
    loss_correlation: Percent = 0.0
    gemodel: GilbertElliott | None = None
    duplicate: Percent = 0.0
    seed: Annotated[int, _NoBool, Field(ge=0, lt=2**63)] = 0
    links: list[LinkOverride] = []
    schedule: list[ScheduleEntry] = []

    @model_validator(mode="after")
    def _loss_models(self):
        if self.gemodel is not None and self.loss > 0:
            raise ValueError("set either loss or gemodel, not both")
        return self


class ZenohConfig(_Strict):
    """Passed to every peer's Zenoh session. By default each peer listens on 127.0.0.1 only,
    on a free port chosen at launch, with multicast scouting off."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] | None = None      # endpoints, e.g. ["tcp/0.0.0.0:7447"]; None: tcp/127.0.0.1:<free port>
    connect: list[str] = []              # extra endpoints to connect to (routers, peers on other hosts)
    multicast_scouting: bool = False
    options: dict[str, Any] = {}         # raw Zenoh config keys (dotted path → JSON value), passed through


class Config(_Strict):
    name: str = "experiment"
    scheme: Literal["averaged", "traditional"] = "averaged"   # S_2N (proposed) or S_1N
    clock: Literal["realtime", "lockstep"] = "realtime"
    integrator: Literal["forward_euler", "semi_implicit_euler"] = "forward_euler"
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = 2.0
    rate_hz: Annotated[float, Field(gt=0, le=100_000, allow_inf_nan=False)] = 1000.0   # 1/T
    svo: SvoConfig = SvoConfig()
    coordination: CoordinationConfig = CoordinationConfig()
    device: DeviceConfig = DeviceConfig()
    coupling: CouplingConfig = CouplingConfig()
    network: NetworkConfig = NetworkConfig()
    zenoh: ZenohConfig = ZenohConfig()
    users: list[UserConfig] | UserPattern

    @field_validator("users", mode="after")
    @classmethod
    def _expand_users(cls, users):
        if isinstance(users, UserPattern):
            return users.expand()
        if len(users) < 2:
            raise ValueError(f"need at least 2 users, got {len(users)}")
        return users

    @model_validator(mode="after")
    def _links_in_range(self):
        n = len(self.users)
        for where, entries in (("network.links", self.network.links), ("network.schedule", self.network.schedule)):
            for i, e in enumerate(entries):
                for end in ("src", "dst"):
                    v = getattr(e, end)
                    if v is not None and v >= n:
                        raise ConfigError(f"{where}[{i}].{end}: must be < {n} (number of users), got {v}")
                if e.src is not None and e.src == e.dst:
                    raise ConfigError(f"{where}[{i}]: src and dst must differ, got {e.src}")
        if self.duration_s * self.rate_hz < 1:
            raise ConfigError(f"duration_s: must give at least one step at rate_hz={self.rate_hz}, got {self.duration_s}")
        return self

    @property
    def n_users(self) -> int:
        return len(self.users)



# ---------------------------------------------------------------- errors, one line each

def _path(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("list[UserConfig]", "UserPattern") or "[" in str(part) or str(part).startswith(("function-", "literal[")):
            continue  # pydantic's union-branch tags are not key paths
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _short(value: Any, limit: int = 60) -> str:
    """repr of an offending input, cut so the error stays one readable line."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _bound(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _message(err: dict) -> str:
    kind, ctx, got = err["type"], err.get("ctx") or {}, err.get("input")
    if kind == "missing":
        return "missing required key"
    if kind == "extra_forbidden":
        return "unknown key (check the spelling; see configs/README.md)"
    for bound, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if bound in ctx and kind.startswith(("greater", "less")):
            return f"must be {op} {_bound(ctx[bound])}, got {_short(got)}"
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected')}, got {_short(got)}"
    if kind in ("float_parsing", "float_type", "int_parsing", "int_type", "int_from_float"):
        return f"must be a number{' (integer)' if kind.startswith('int') else ''}, got {_short(got)}"
    if kind == "finite_number":
        return f"must be finite, got {_short(got)}"
    if kind in ("string_type", "string_unicode"):
        return f"must be a string, got {_short(got)}"
    if kind in ("bool_type", "bool_parsing"):
        return f"must be true or false, got {_short(got)}"
    if kind in ("dict_type", "model_type", "model_attributes_type"):
        return f"must be a mapping of keys, got {type(got).__name__} {_short(got)}"
    if kind == "list_type":
        return f"must be a list, got {type(got).__name__} {_short(got)}"
    if kind == "invalid_key":
        return f"keys must be strings, got {_short(got)}"
    if kind == "recursion_loop":
        return "the value refers to itself (a YAML anchor loop)"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    return msg.replace("\n", " ")


def _first_error(exc: ValidationError) -> str:
    errors = exc.errors(include_url=False)
    # A union (users: list | pattern) reports one error per branch; prefer the one that went deepest.
    best = max(errors, key=lambda e: len([p for p in e["loc"] if p not in ("list[UserConfig]", "UserPattern")]))
    if errors and all(e["loc"][:1] == ("users",) for e in errors) and any(
            e["loc"][1:2] == ("list[UserConfig]",) and e["type"] == "list_type" for e in errors) and any(
            e["loc"][1:2] == ("UserPattern",) and e["type"] in ("model_type", "model_attributes_type") for e in errors):
        return "users: must be a list of users or {count: N, ...}"
    own = (best.get("ctx") or {}).get("error")
    if isinstance(own, ConfigError):   # raised by a model validator: it already names its key path
        return str(own)
    loc = best["loc"][:-1] if best["type"] == "invalid_key" else best["loc"]
    return f"{_path(loc)}: {_message(best)}"


def validate(raw: Any) -> Config:
    """Validate a mapping (as loaded from YAML, overrides applied). Raises ConfigError."""
    if not isinstance(raw, dict):
        raise ConfigError(f"(top level): a config must be a mapping of keys, got {type(raw).__name__}")
    try:
        return Config.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_first_error(exc)) from None
    except ConfigError:
        raise
    except (RecursionError, TypeError, ValueError, OverflowError) as exc:
        # Whatever a YAML file can hold (self-referencing anchors, odd types) ends as one line.
        raise ConfigError(f"(top level): cannot read the config: {type(exc).__name__}") from None


# ---------------------------------------------------------------- overrides

_PIECE = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)?(?P<idx>(\[-?[0-9]+\])*)$")


def parse_override(text: str) -> tuple[list[str | int], Any]:
    """``key.path=value`` → (path parts, YAML-parsed value). ``users[1].force_n=-7`` indexes lists."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected key.path=value")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"--set {text}: empty key")
    parts: list[str | int] = []
    for piece in key.split("."):
        match = _PIECE.match(piece)
        if not piece or match is None or (not match["name"] and not parts):
            raise ConfigError(f"--set {text}: malformed key path (expected e.g. svo.mass_kg or users[1].force_n)")
        if match["name"]:
            parts.append(match["name"])
        parts.extend(int(i) for i in re.findall(r"-?[0-9]+", match["idx"]))
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError:
        parsed = value
    return parts, parsed


def apply_override(raw: dict, text: str) -> dict:
    """Apply one ``--set key.path=value`` to a raw config mapping (in place; returns it)."""
    parts, value = parse_override(text)
    key = text.split("=", 1)[0].strip()
    node: Any = raw
    for depth, part in enumerate(parts[:-1]):
        nxt = parts[depth + 1]
        if isinstance(part, int):
            if not isinstance(node, list) or not -len(node) <= part < len(node):
                raise ConfigError(f"{key}: no such list index {part}")
            node = node[part]
            continue
        if not isinstance(node, dict):
            raise ConfigError(f"{key}: cannot set {part!r} inside a {type(node).__name__}, only inside a mapping")
        if node.get(part) is None:
            node[part] = [] if isinstance(nxt, int) else {}
        node = node[part]
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or not -len(node) <= last < len(node):
            raise ConfigError(f"{key}: no such list index {last}")
        node[last] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise ConfigError(f"{key}: cannot set {last!r} inside a {type(node).__name__}, only inside a mapping")
    return raw


# ---------------------------------------------------------------- loading

def load_raw(path: str | Path) -> dict:
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{path}: no such config file")
    if p.is_dir():
        raise ConfigError(f"{path}: is a directory, not a config file")
    try:
        raw = yaml.safe_load(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (UTF-8) file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid syntax"
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from None
    if raw is None:
        raise ConfigError(f"{path}: empty config file")
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: a config must be a mapping of keys, got {type(raw).__name__}")
    return raw


def load(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Load a YAML config, apply ``--set`` overrides in order, validate. Raises ConfigError."""
    raw = load_raw(path)
    for text in overrides:
        apply_override(raw, text)
    return validate(raw)


def resolved(cfg: Config) -> dict:
    """The resolved config as plain JSON-able data: users expanded, every default filled in."""
    return cfg.model_dump(mode="json")
