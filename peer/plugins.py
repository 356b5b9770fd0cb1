"""A lab's own code found by the name a config gives it: the one lookup behind both registries
of outside code (coordination schemes, peer.model.schemes; device drivers, peer.device.driver).

A name that is not built in is, in this order, an installed package's entry point in the
registry's group (``[project.entry-points."haptic_coop.schemes"] skyhook = "lab.skyhook:SCHEME"``)
or an import path ``package.module:ATTRIBUTE``. Each registry says the problem in its own words
around :class:`PluginError`'s ``problem`` (``scheme: …``, ``device.driver …``).
"""

from __future__ import annotations

import importlib
from collections.abc import Container
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from importlib import metadata

__all__ = ["PluginError", "entry_points", "find", "is_import_path", "load_path"]


class PluginError(LookupError):
    """``name`` names no loadable object; ``problem`` says why, in words that follow the name."""

    def __init__(self, problem: str):
        super().__init__(problem)
        self.problem = problem


def entry_points(group: str, *, built_in: Container[str] = ()) -> dict[str, metadata.EntryPoint]:
    """The installed entry points of ``group`` by name, those shadowed by ``built_in`` names aside."""
    from importlib import metadata  # ~20 ms: only once a name is not built in (not every peer's start)

    return {ep.name: ep for ep in metadata.entry_points(group=group) if ep.name not in built_in}


def is_import_path(name: str) -> bool:
    """Whether ``name`` has the shape ``package.module:ATTRIBUTE`` (dotted identifiers, one colon)."""
    return name.count(":") == 1 and all(p.isidentifier() for p in name.replace(":", ".").split("."))


def load_path(path: str) -> Any:
    """The object at import path ``package.module:ATTRIBUTE``; PluginError naming the missing part."""
    module, _, attribute = path.partition(":")
    try:
        obj: Any = importlib.import_module(module)
    except ImportError as exc:
        raise PluginError(f"cannot import {module} ({exc})") from None
    for part in attribute.split("."):
        if not hasattr(obj, part):
            raise PluginError(f"{module} has no {attribute}")
        obj = getattr(obj, part)
    return obj


def find(name: str, installed: dict[str, metadata.EntryPoint]) -> Any | None:
    """What ``name`` names among ``installed`` (entry points) or as an import path; None if it has
    neither shape (the caller lists what it could have been); PluginError if it fails to load."""
    if name in installed:
        try:
            return installed[name].load()
        except Exception as exc:  # noqa: BLE001 — a lab's package can fail to import in any way
            raise PluginError(f"its entry point {installed[name].value} fails to load ({exc})") from None
    if is_import_path(name):
        return load_path(name)
    return None
