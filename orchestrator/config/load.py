"""Loading a config: YAML in, ``--set`` overrides applied, validated, resolved to one plain dict.

Errors are raised as :class:`ConfigError` with one line naming the key path, e.g.
``svo.mass_kg: must be > 0, got -1``.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from haptic_coop.orchestrator.config.errors import ConfigError, first_error
from haptic_coop.orchestrator.config.scenario import load_csv_samples
from haptic_coop.orchestrator.config.schema import Config


def validate(raw: Any, base_dir: Path | None = None) -> Config:
    """Validate a mapping (as loaded from YAML, overrides applied). Raises ConfigError.

    ``base_dir``: the folder a csv profile's relative ``path`` is relative to (the config
    file's; None: the working folder). Its samples are read here, once, into the config.
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"(top level): a config must be a mapping of keys, got {type(raw).__name__}")
    try:
        cfg = Config.model_validate(raw)
        load_csv_samples(cfg, base_dir)
        return cfg
    except ValidationError as exc:
        raise ConfigError(first_error(exc)) from None
    except ConfigError:
        raise
    except (RecursionError, TypeError, ValueError, OverflowError) as exc:
        # Whatever a YAML file can hold (self-referencing anchors, odd types) ends as one line.
        raise ConfigError(f"(top level): cannot read the config: {type(exc).__name__}") from None


# ---------------------------------------------------------------- overrides

_PIECE = re.compile(r"^(?P<name>[A-Za-z_][A-Za-z0-9_]*)?(?P<idx>(\[-?[0-9]+\])*)$")


def key_parts(key: str, where: str) -> list[str | int]:
    """``users[1].force_n`` → ["users", 1, "force_n"]; ``where`` names the key's origin in the error
    (``--set users[1].force_n=-7``)."""
    parts: list[str | int] = []
    for piece in key.split("."):
        match = _PIECE.match(piece)
        if not piece or match is None or (not match["name"] and not parts):
            raise ConfigError(f"{where}: malformed key path (expected e.g. svo.mass_kg or users[1].force_n)")
        if match["name"]:
            parts.append(match["name"])
        parts.extend(int(i) for i in re.findall(r"-?[0-9]+", match["idx"]))
    return parts


def parse_override(text: str) -> tuple[list[str | int], Any]:
    """``key.path=value`` → (path parts, YAML-parsed value). ``users[1].force_n=-7`` indexes lists."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected key.path=value")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"--set {text}: empty key")
    parts = key_parts(key, f"--set {text}")
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError:
        parsed = value
    return parts, parsed


def apply_override(raw: dict, text: str) -> dict:
    """Apply one ``--set key.path=value`` to a raw config mapping (in place; returns it)."""
    parts, value = parse_override(text)
    return set_value(raw, text.split("=", 1)[0].strip(), parts, value)


def set_value(raw: dict, key: str, parts: list[str | int], value: Any) -> dict:
    """Set ``value`` at the key path ``parts`` (``key`` as written, for the error) of a raw config
    mapping, creating the mappings and lists on the way (in place; returns it)."""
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


def shipped_configs() -> dict[str, Path]:
    """The configs shipped with the package (the repository's configs/ folder): {file name: path}."""
    folder = Path(str(resources.files("haptic_coop.configs")))
    return {p.name: p for p in sorted(folder.glob("*.yaml"))}


def find_config(path: str | Path) -> Path:
    """``path`` if it exists, else the shipped config of that name (``three_users_avg.yaml``,
    ``configs/three_users_avg.yaml`` or ``three_users_avg``), so the shipped configs work from
    any folder after a normal install. ConfigError naming the shipped ones otherwise."""
    p = Path(path)
    if p.exists():
        return p
    shipped = shipped_configs()
    if p.parent in (Path("."), Path("configs")):
        for name in (p.name, f"{p.name}.yaml"):
            if name in shipped:
                return shipped[name]
    raise ConfigError(f"{path}: no such config file (shipped: {', '.join(shipped) or 'none'})")


def load_raw(path: str | Path) -> dict:
    p = find_config(path)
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
    """Load a YAML config, apply ``--set`` overrides in order, validate. Raises ConfigError.

    A csv profile's ``path`` is relative to the config file's folder."""
    raw = load_raw(path)
    for text in overrides:
        apply_override(raw, text)
    return validate(raw, base_dir=find_config(path).resolve().parent)


def resolved(cfg: Config) -> dict:
    """The resolved config as plain JSON-able data: users expanded, every default filled in."""
    return cfg.model_dump(mode="json")
