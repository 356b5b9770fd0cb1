"""Output folders: created and proven writable before any work starts (a bad ``--out`` costs nothing)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from haptic_coop.orchestrator.config import ConfigError

__all__ = ["output_dir"]


def output_dir(path: str | Path | None, default: str | Path | None = None, *, option: str = "--out") -> Path | None:
    """The output folder ``path`` (or ``default``), created and proven writable now, before any work;
    ``option`` names ``path`` in the error (``--out``, or the API's ``out``).

    ConfigError (exit 2, one line) if it cannot be: under a file, on a read-only or special
    filesystem, without permission. None if neither is given.
    """
    chosen = path if path is not None else default
    if chosen is None:
        return None
    out = Path(chosen)
    option = option if path is not None else "the output folder"
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{option} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-check-"):
            pass
    except OSError as exc:
        raise ConfigError(f"{option} {out}: cannot write there ({exc.strerror or type(exc).__name__})") from None
    return out
