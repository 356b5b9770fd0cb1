"""Coordination schemes: how the users' SVO copies are held together. One module per scheme, found
by its config name through this registry; nothing outside a scheme's module names a scheme.

A config's ``scheme`` is one of three things, tried in this order:

* a built-in scheme's name (:data:`BUILT_IN`: ``traditional``, ``averaged``, ``wave``, ``centralized``);
* the name of an installed one: a package that declares an entry point in the group
  :data:`ENTRY_POINTS` (``[project.entry-points."haptic_coop.schemes"] skyhook = "lab.skyhook:SCHEME"``);
* an import path ``package.module:ATTRIBUTE`` to a scheme object on the Python path.

The orchestrator and every peer resolve it the same way, each in its own process, so a scheme
from outside the package must be installed (or on the path) on every host of a run, and the run
executes its code there (docs/schemes.md: what a scheme is, how to write one, what that means
for trust). :func:`names` lists the built-in and installed ones in their order of presentation
(tables, figures, sweeps iterate over it); :func:`get` returns one, checked (:func:`check`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from importlib import metadata

from haptic_coop.peer import plugins
from haptic_coop.peer.model.schemes import averaged, centralized, traditional, wave
from haptic_coop.peer.model.schemes.mean import MeanCoupled

Scheme = Any  # any object with the attributes of REQUIRED (MeanCoupled is the built-in family)

ENTRY_POINTS = "haptic_coop.schemes"
BUILT_IN: dict[str, Scheme] = {
    s.name: s for s in (traditional.SCHEME, averaged.SCHEME, wave.SCHEME, centralized.SCHEME)
}
# What every scheme has (docs/schemes.md says what each is for): a stateless one steps the site
# state from the received pairs (``update``); a ``stateful`` one keeps a node of its own beside it.
REQUIRED = ("description", "message_fields", "coordination_gain", "join", "message")
REQUIRED_STATELESS = ("update",)
REQUIRED_STATEFUL = (
    "terms",
    "start",
    "step",
    "join_node",
    "stale_policies",
    "linear_node",
    "linear_fields",
    "linear_step",
    "free_modes",
)
# What a state message carries: one pair of floats (network.wire.codec), broadcast (version 2: the
# sender's copy state, or a stateful scheme's pair) or one per receiver (``per_receiver``: version 3).
WIRE_FIELDS = ("x_copy", "v_copy")

_loaded: dict[str, Scheme] = {}
_installed: dict[str, metadata.EntryPoint] | None = None

__all__ = ["BUILT_IN", "ENTRY_POINTS", "MeanCoupled", "Scheme", "SchemeError", "check", "get", "names"]


def _entry_points() -> dict[str, metadata.EntryPoint]:
    global _installed
    if _installed is None:
        _installed = plugins.entry_points(ENTRY_POINTS, built_in=BUILT_IN)
    return _installed


def names() -> tuple[str, ...]:
    """Every built-in and installed scheme's name, in the order tables and figures show them
    (the built-in ones first)."""
    return (*BUILT_IN, *sorted(_entry_points()))


class SchemeError(ValueError):
    """A ``scheme`` that cannot be used; ``problem`` says why in words that follow the key
    (``scheme: <problem>``, as a config error reads)."""

    def __init__(self, problem: str):
        super().__init__(f"scheme: {problem}")
        self.problem = problem


def check(scheme: Scheme, name: str) -> Scheme:
    """``scheme`` if it has what a scheme must have; SchemeError naming what it lacks."""
    extra = REQUIRED_STATEFUL if getattr(scheme, "stateful", False) else REQUIRED_STATELESS
    missing = [a for a in (*REQUIRED, *extra) if not hasattr(scheme, a)]
    if missing:
        raise SchemeError(f"{name!r} is not a scheme: it has no {', '.join(missing)} (docs/schemes.md)")
    fields = tuple(scheme.message_fields)
    stateful, per_receiver = getattr(scheme, "stateful", False), getattr(scheme, "per_receiver", False)
    if per_receiver and not stateful:  # a stateless scheme's message is its copy state, the same for all
        raise SchemeError(f"{name!r}: a per-receiver message comes from a node of its own (stateful = True)")
    if stateful:
        if len(fields) != 2:
            raise SchemeError(f"{name!r}: a stateful scheme's message is a pair (per receiver or to all), got {fields}")
    elif fields != WIRE_FIELDS:
        raise SchemeError(
            f"{name!r}: message_fields must be {WIRE_FIELDS} (what a state message carries), got {fields}"
        )
    return scheme


def get(name: str) -> Scheme:
    """The scheme called ``name`` (module docstring: built-in, installed, or an import path),
    loaded once per process and checked; SchemeError saying what is wrong otherwise."""
    if name in BUILT_IN:
        return BUILT_IN[name]
    if name in _loaded:
        return _loaded[name]
    try:
        obj = plugins.find(name, _entry_points())
    except plugins.PluginError as exc:
        raise SchemeError(f"{name!r}: {exc.problem}") from None
    if obj is None:
        listed = " or ".join(repr(n) for n in names())
        raise SchemeError(f"must be one of {listed} (or a package.module:ATTRIBUTE), got {name!r}")
    _loaded[name] = check(obj, name)
    return _loaded[name]
