"""Scenario sections of a user: force profiles, the hand model, and the checks that need the whole config.

Profiles (``users[i].force`` and ``users[i].hand.target``) are one pydantic model per kind,
built for both quantities from peer.model.profiles (the kinds and field names are written
there once): a force's fields end in ``_n`` [N], a target's in ``_m`` [m]. A ``csv`` profile's
file is read by :func:`load_csv_samples` when the config is loaded (the loader knows the
config file's folder); its samples then travel inside the resolved config.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import Field, create_model, model_validator

from haptic_coop.orchestrator.config.errors import ConfigError
from haptic_coop.orchestrator.config.fields import Finite, NonNegative, Positive, _Strict
from haptic_coop.peer.model.membership import event_step
from haptic_coop.peer.model.params import SERVER
from haptic_coop.peer.model.profiles import FORCE, TARGET, Quantity

# A csv profile's samples travel in the resolved config (JSON, to every peer, into summary.json):
# a longer recording must be resampled or cut first.
MAX_CSV_ROWS = 100_000


def _increasing(times: list[float]) -> None:
    for i in range(1, len(times)):
        if not times[i] > times[i - 1]:
            raise ValueError(f"t_s must increase strictly: t_s[{i}] = {times[i]:g} after {times[i - 1]:g}")


def _check_table(model):
    level = model.__class__.quantity.level
    values = getattr(model, level)
    if values is None and getattr(model, "t_s", None) is None:
        return model  # a csv whose file is not read yet
    if len(model.t_s) != len(values) or not model.t_s:
        raise ValueError(f"t_s and {level} must have the same length, at least 1 (got {len(model.t_s)}, {len(values)})")
    _increasing(model.t_s)
    return model


def _check_ramp(model):
    if not model.end_s > model.start_s:
        raise ValueError(f"end_s must be > start_s ({model.start_s:g}), got {model.end_s:g}")
    return model


def _kinds(q: Quantity, tag: str) -> Any:
    """The discriminated union of every profile kind for quantity ``q`` (``tag``: a class-name prefix)."""
    u = q.suffix

    def model(kind: str, validators: dict | None = None, **fields: Any):
        cls = create_model(
            f"{tag}{kind.capitalize()}",
            __base__=_Strict,
            __validators__=validators or {},
            kind=(Literal[kind], ...),
            **fields,
        )
        cls.quantity = q  # type: ignore[attr-defined]  # the validators read the field names from it
        return cls

    table_check = {"check": model_validator(mode="after")(_check_table)}
    kinds = [
        model("constant", **{q.level: (Finite, ...)}),
        model("step", at_s=(NonNegative, ...), **{f"before{u}": (Finite, ...), f"after{u}": (Finite, ...)}),
        model(
            "ramp",
            {"check": model_validator(mode="after")(_check_ramp)},
            start_s=(NonNegative, ...),
            end_s=(Positive, ...),
            **{f"from{u}": (Finite, ...), f"to{u}": (Finite, ...)},
        ),
        model(
            "sine",
            frequency_hz=(Positive, ...),
            phase_deg=(Finite, 0.0),
            **{f"offset{u}": (Finite, 0.0), f"amplitude{u}": (Finite, ...)},
        ),
        model(
            "chirp",
            f0_hz=(Positive, ...),
            f1_hz=(Positive, ...),
            duration_s=(Positive, ...),
            **{f"offset{u}": (Finite, 0.0), f"amplitude{u}": (Finite, ...)},
        ),
        model("table", table_check, t_s=(list[NonNegative], ...), **{q.level: (list[Finite], ...)}),
        model(
            "csv",
            table_check,
            path=(str, ...),
            time_column=(str, "t_s"),
            t_s=(list[NonNegative] | None, None),  # filled in by the loader from the file
            **{q.column: (str, q.level), q.level: (list[Finite] | None, None)},
        ),
    ]
    return Annotated[Union[tuple(kinds)], Field(discriminator="kind")]  # noqa: UP007 — a runtime tuple of classes


ForceProfile = _kinds(FORCE, "Force")
TargetProfile = _kinds(TARGET, "Target")


class HandConfig(_Strict):
    """The user as a spring-damper pulling the device toward a target: F_h = K_h (x_t − x_HD) − B_h ẋ_HD."""

    stiffness: NonNegative  # K_h [N/m]
    damping: NonNegative = 0.0  # B_h [N·s/m]
    target: TargetProfile  # x_t(t) [m]


# ---------------------------------------------------------------- checks on the whole config


def _profile_times(spec: dict | None) -> list[tuple[str, float]]:
    """(key, time) of a profile's event times, which must lie inside the run."""
    if spec is None:
        return []
    if spec["kind"] == "step":
        return [("at_s", spec["at_s"])]
    if spec["kind"] == "ramp":
        return [("start_s", spec["start_s"]), ("end_s", spec["end_s"])]
    return []


def check_users(users: list, duration_s: float, rate_hz: float) -> None:
    """Membership and profile times inside the run, join before leave, at least 2 users at step 0. ConfigError."""
    for i, u in enumerate(users):
        where = f"users[{i}]"
        if u.join_s >= duration_s:
            raise ConfigError(f"{where}.join_s: must be < duration_s ({duration_s:g}), got {u.join_s:g}")
        if u.leave_s is not None:
            if u.leave_s > duration_s:
                raise ConfigError(f"{where}.leave_s: must be <= duration_s ({duration_s:g}), got {u.leave_s:g}")
            j, lv = event_step(u.join_s, rate_hz), event_step(u.leave_s, rate_hz)
            if not lv > j:
                after = f"must come after join_s ({u.join_s:g} s, step {j})"
                raise ConfigError(f"{where}.leave_s: {after}, got {u.leave_s:g} s (step {lv})")
        specs = [("force", u.force), ("hand.target", u.hand.target if u.hand else None)]
        for name, spec in specs:
            for key, t in _profile_times(spec.model_dump() if spec is not None else None):
                if t > duration_s:
                    raise ConfigError(f"{where}.{name}.{key}: must be <= duration_s ({duration_s:g}), got {t:g}")
    at_start = [i for i, u in enumerate(users) if event_step(u.join_s, rate_hz) == 0 and u.role != SERVER]
    if len(at_start) < 2:
        raise ConfigError(
            f"users: at least 2 users must be present at step 0 (join_s < {0.5 / rate_hz:g} s), got {at_start}"
        )


# ---------------------------------------------------------------- csv files


def _csv_profiles(cfg) -> list[tuple[str, Any]]:
    out = []
    for i, u in enumerate(cfg.users):
        if u.force is not None and u.force.kind == "csv":
            out.append((f"users[{i}].force", u.force))
        if u.hand is not None and u.hand.target.kind == "csv":
            out.append((f"users[{i}].hand.target", u.hand.target))
    return out


def load_csv_samples(cfg, base_dir: Path | None) -> None:
    """Read every csv profile not yet read: ``path`` relative to ``base_dir`` (the config file's
    folder; None: the working folder) becomes absolute, its columns become the samples. ConfigError."""
    for where, spec in _csv_profiles(cfg):
        q = spec.__class__.quantity
        if spec.t_s is not None and getattr(spec, q.level) is not None:
            continue  # resolved already (a resolved config validated again): its samples travel with it
        path = Path(spec.path).expanduser()
        if not path.is_absolute():
            path = (base_dir or Path.cwd()) / path
        path = path.resolve()
        times, values = _read_columns(where, path, spec.time_column, getattr(spec, q.column), q)
        try:
            _increasing(times)
        except ValueError as exc:
            raise ConfigError(f"{where}.path: {path}: {exc}") from None
        spec.path, spec.t_s = str(path), times
        setattr(spec, q.level, values)


def _read_columns(where: str, path: Path, time_column: str, value_column: str, q: Quantity):
    if not path.is_file():
        raise ConfigError(f"{where}.path: no such file {str(path)!r} (a relative path is relative to the config file)")
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            header = [h.strip() for h in reader.fieldnames or []]
            reader.fieldnames = header
            for key, column in (("time_column", time_column), (q.column, value_column)):
                if column not in header:
                    raise ConfigError(f"{where}.{key}: {column!r} is not a column of {path} (columns: {header})")
            times, values = [], []
            for row in reader:
                if len(times) >= MAX_CSV_ROWS:
                    raise ConfigError(f"{where}.path: {path} has more than {MAX_CSV_ROWS} rows (resample it first)")
                times.append(_number(where, path, reader.line_num, time_column, row.get(time_column), time=True))
                values.append(_number(where, path, reader.line_num, value_column, row.get(value_column)))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{where}.path: cannot read {path}: {type(exc).__name__}") from None
    if not times:
        raise ConfigError(f"{where}.path: {path} has no data rows")
    return times, values


def _number(where: str, path: Path, line: int, column: str, text: Any, time: bool = False) -> float:
    try:
        value = float(str(text).strip())
    except ValueError:
        raise ConfigError(f"{where}.path: {path} line {line}: {column} {text!r} is not a number") from None
    if not math.isfinite(value) or (time and value < 0):
        raise ConfigError(f"{where}.path: {path} line {line}: {column} {text!r} must be finite{' and >= 0' * time}")
    return value
