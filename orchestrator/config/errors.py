"""ConfigError, and pydantic's validation errors turned into one line naming the key path."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from haptic_coop.peer.model.profiles import KINDS


class ConfigError(ValueError):
    """A config that cannot be used; ``str(err)`` is one line: ``key.path: problem``."""


# ---------------------------------------------------------------- errors, one line each


# The tags of a profile's discriminated union, which pydantic puts into an error's location.
_PROFILE_KINDS = set(KINDS)
_PROFILE_KEYS = ("force", "target")


def _path(loc: tuple) -> str:
    out = ""
    previous = None
    for part in loc:
        part_was, previous = previous, part
        if part_was in _PROFILE_KEYS and part in _PROFILE_KINDS:
            continue  # users[0].force.csv.path is users[0].force.path
        if isinstance(part, int):
            out += f"[{part}]"
        elif (
            part in ("list[UserConfig]", "UserPattern")
            or "[" in str(part)
            or str(part).startswith(("function-", "literal["))
        ):
            continue  # pydantic's union-branch tags are not key paths
        else:
            text = str(part) if str(part).isprintable() else repr(str(part))  # a key may hold a newline
            out += ("." if out else "") + text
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
    if kind == "union_tag_invalid":
        return f"kind: must be one of ({ctx.get('expected_tags')}), got {_short(ctx.get('tag'))}"
    if kind == "union_tag_not_found":
        return f"missing key 'kind' (one of {', '.join(KINDS)})"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    return msg.replace("\n", " ")


def _branch(part) -> bool:
    """A union's branch tag in an error's location (``users``: a list of users, or the pattern)."""
    return isinstance(part, str) and (part.startswith("list[") or part == "UserPattern")


def first_error(exc: ValidationError) -> str:
    errors = exc.errors(include_url=False)
    # A union (users: list | pattern) reports one error per branch; prefer the one that went deepest.
    best = max(errors, key=lambda e: len([p for p in e["loc"] if not _branch(p)]))
    if (
        errors
        and all(e["loc"][:1] == ("users",) for e in errors)
        and any(_branch(e["loc"][1]) and e["type"] == "list_type" for e in errors if len(e["loc"]) > 1)
        and any(
            e["loc"][1:2] == ("UserPattern",) and e["type"] in ("model_type", "model_attributes_type") for e in errors
        )
    ):
        return "users: must be a list of users or {count: N, ...}"
    own = (best.get("ctx") or {}).get("error")
    if isinstance(own, ConfigError):  # raised by a model validator: it already names its key path
        return str(own)
    loc = best["loc"][:-1] if best["type"] == "invalid_key" else best["loc"]
    return f"{_path(loc)}: {_message(best)}"
