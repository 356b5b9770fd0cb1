"""Coordination schemes: how the users' SVO copies are held together. One module per scheme, found
by its config name through this registry; nothing outside a scheme's module names a scheme.

:func:`names` lists them in their order of presentation (tables, figures, sweeps iterate over it);
:func:`get` returns one. Every scheme has a ``name`` (the config's ``scheme``), the paper's
``symbol`` where the paper has one, a one-line ``description`` and its coordination law.
"""

from __future__ import annotations

from haptic_coop.peer.model.schemes import averaged, traditional
from haptic_coop.peer.model.schemes.mean import MeanCoupled

Scheme = MeanCoupled  # every registered scheme is of the mean-coupled family so far

_REGISTRY: dict[str, Scheme] = {s.name: s for s in (traditional.SCHEME, averaged.SCHEME)}

__all__ = ["Scheme", "get", "names"]


def names() -> tuple[str, ...]:
    """Every registered scheme's name, in the order tables and figures show them."""
    return tuple(_REGISTRY)


def get(name: str) -> Scheme:
    """The scheme called ``name``; ValueError naming the registered ones otherwise."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"scheme must be one of {list(_REGISTRY)}, got {name!r}") from None
