"""JSON for numpy values: plain numbers and lists."""

from __future__ import annotations

from typing import Any


def jsonable(obj: Any):
    """``json.dump(..., default=jsonable)``: numpy scalars and arrays as plain numbers and lists."""
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")
