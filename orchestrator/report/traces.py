"""Writing a run's trajectories to disk: every array in trace.npz, one row per step in trace.csv.

Works for any :class:`orchestrator.reference.Trace` (reference or distributed run). Each
file is written whole or not at all (orchestrator.report.atomic).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from haptic_coop.network.wire.control import SITE_COLUMNS, UNITS
from haptic_coop.orchestrator.report.atomic import write_atomic

# Per-user columns of trace.csv, in this order for every user i: the physical ones, then the live mask.
CSV_FIELDS = (*SITE_COLUMNS, "live")


def _unit_suffix(name: str) -> str:
    """The unit as a column-name suffix, as in t_s: _m, _m_s (m/s), _N; none for the live mask."""
    unit = UNITS.get(name)
    return "" if unit is None else "_" + unit.replace("/", "_")


def csv_header(n_users: int) -> list[str]:
    """Column names of trace.csv: t_s, then for each user i (from 0) the CSV_FIELDS suffixed _i and
    their unit: x_device_0_m, v_device_0_m_s, x_copy_0_m, v_copy_0_m_s, f_coupling_0_N, ..., live_0."""
    return ["t_s"] + [f"{name}_{i}{_unit_suffix(name)}" for i in range(n_users) for name in CSV_FIELDS]


def csv_table(trace) -> np.ndarray:
    """(n_steps+1, 1 + 8N) array: t_s [s], then per user x_HD [m], ẋ_HD [m/s], x_O [m], ẋ_O [m/s],
    F_VC, F_T, F_h [N] (NaN where the user has no state) and live (1: the user has a state at that row)."""
    per_user = np.stack([getattr(trace, name).astype(float) for name in CSV_FIELDS], axis=-1)  # (rows, N, 8)
    return np.column_stack([trace.t_s, per_user.reshape(per_user.shape[0], -1)])


def write_npz(path: str | Path, trace) -> Path:
    """``trace.npz``: every array of the Trace, by field name."""
    return write_atomic(path, lambda f: np.savez_compressed(f, **trace.arrays()))


def write_csv(path: str | Path, trace) -> Path:
    """``trace.csv``: one row per step (:func:`csv_header`); repr-exact floats (%.17g), so a
    round trip is bit-exact."""
    header = ",".join(csv_header(trace.n_users))
    return write_atomic(
        path, lambda f: np.savetxt(f, csv_table(trace), delimiter=",", fmt="%.17g", header=header, comments="")
    )


def write_traces(out_dir: str | Path, trace) -> list[Path]:
    """Write ``trace.npz`` and ``trace.csv`` into ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return [write_npz(out / "trace.npz", trace), write_csv(out / "trace.csv", trace)]


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a trace.npz, by field name (to rebuild a Trace: ``Trace(**read_npz(p))``)."""
    with np.load(path) as data:
        return {name: data[name] for name in data.files}
