"""How a coordination scheme looks in a figure or a table: one marker, colour and label per
scheme, taken by its place in the registry (peer.model.schemes), so every figure draws a scheme
the same way and a new scheme needs nothing here."""

from __future__ import annotations

from haptic_coop.peer.model import schemes

_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:olive", "tab:cyan")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")

__all__ = ["scheme_label", "scheme_style"]


def scheme_label(name: str) -> str:
    """``traditional (S_1N)``: the name, and the paper's symbol where the scheme has one."""
    symbol = getattr(schemes.get(name), "symbol", "")
    return f"{name} ({symbol})" if symbol else name


def scheme_style(name: str) -> dict[str, str]:
    """matplotlib keyword arguments for ``name``'s line: its colour, marker and label."""
    i = schemes.names().index(name) if name in schemes.names() else len(schemes.names())
    return {"color": _COLOURS[i % len(_COLOURS)], "marker": _MARKERS[i % len(_MARKERS)], "label": scheme_label(name)}
