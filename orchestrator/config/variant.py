"""Derived configs: a resolved config with some keys changed, the one helper every analysis uses.

Policy on validation: :func:`variant` validates and resolves the result by default, so a
derived config is exactly what loading a file with those ``--set`` overrides would give
(users expanded, defaults filled in, bad values a :class:`ConfigError`). The bisection and
grid searches of orchestrator.analysis.stability pass ``validate=False``: they change one
numeric key of an already validated config to positive values the schema accepts, and
validating every one of their ~40 evaluations would add ~50 µs to each ~230 µs eigenvalue
verdict (N = 3).
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

from haptic_coop.orchestrator.config.load import resolved, validate


def _set(node: Any, path: str, value: Any) -> None:
    parts = path.split(".")
    for part in parts[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[parts[-1]] = value


def variant(cfg: Mapping[str, Any], changes: Mapping[str, Any], *, validate_result: bool = True) -> dict:
    """A copy of the resolved ``cfg`` with every dotted key of ``changes`` set, e.g.
    ``variant(cfg, {"svo.mass_kg": 0.1, "scheme": "traditional", "users": {"count": 8}})``.

    ``cfg`` is never modified. With ``validate_result`` (default) the copy is validated and
    resolved (ConfigError if it is not a valid config); see the module docstring.
    """
    out = copy.deepcopy(dict(cfg))
    for path, value in changes.items():
        _set(out, path, copy.deepcopy(value))
    return resolved(validate(out)) if validate_result else out


__all__ = ["variant"]
