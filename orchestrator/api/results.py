"""What the API returns: a run's or a simulation's :class:`Result`, a stability :class:`Boundary`,
a :class:`SweepResult`. Each holds ``summary``, exactly the JSON the command line prints or writes
for the same config (docs/outputs.md lists every key), and typed views of the numbers in it.

pandas is optional (``pip install 'haptic-coop[pandas]'``): only ``to_pandas()`` needs it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np

from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.peer.model.params import human_indices

if TYPE_CHECKING:
    import pandas

__all__ = ["Boundary", "Result", "SweepResult", "trace_columns"]


def _pandas():
    try:
        import pandas
    except ImportError:
        raise ImportError("to_pandas() needs pandas: pip install 'haptic-coop[pandas]' (or pandas)") from None
    return pandas


def trace_columns(trace) -> dict[str, np.ndarray]:
    """A Trace's columns keyed like trace.csv's header: ``t_s``, ``x_device_0_m``, ``v_device_0_m_s``,
    ``x_copy_0_m``, …, ``live_0`` (orchestrator.report.traces.csv_header), each an (n_steps+1,) array."""
    from haptic_coop.orchestrator.report.traces import csv_header, csv_table

    if trace is None:
        return {}
    table = csv_table(trace)
    return {name: np.ascontiguousarray(table[:, j]) for j, name in enumerate(csv_header(trace.n_users))}


@dataclass(frozen=True, eq=False)
class Result:
    """A simulation (:func:`haptic_coop.simulate`) or a run of real peers (:func:`haptic_coop.run`).

    Attributes
    ----------
    summary : dict
        summary.json's content, key for key (docs/outputs.md: "run" or "simulate").
    config : dict
        The resolved config it ran (``summary["config"]``).
    out : pathlib.Path or None
        The folder its files were written to (None: none written).
    """

    summary: dict[str, Any]
    config: dict[str, Any]
    out: Any = None
    _trace: Any = field(default=None, repr=False)
    _run: Any = field(default=None, repr=False)  # the engine's RunResult (run only), for save()

    def __repr__(self) -> str:
        d = self.delta_final_m
        return (
            f"Result({self.config.get('name')!r}, {self.summary.get('clock', 'reference')}, N={self.n_users}, "
            f"stable={self.stable}, delta_final_m={'None' if d is None else f'{d:.4g}'})"
        )

    @property
    def n_users(self) -> int:
        """N, the users (a scheme's server node not counted)."""
        return len(human_indices(self.config))

    @property
    def positions_final_m(self) -> np.ndarray:
        """(N,) final SVO copy positions x_O [m]; NaN for a user not live at the end (summary: null)."""
        pos = self.summary.get("positions_final_m") or [None] * self.n_users
        return np.array([np.nan if x is None else x for x in pos], dtype=float)

    @property
    def delta_final_m(self) -> float | None:
        """Δ [m], the position coherence (eq. 16) of the final copy positions; None if it diverged."""
        return self.summary.get("delta_final_m")

    @property
    def stable(self) -> bool | None:
        return self.summary.get("stable")

    @property
    def health(self) -> dict[str, Any] | None:
        """A run's health (``verdict``: ok or degraded, with its reasons); None for a simulation."""
        return self.summary.get("health")

    @property
    def exit_status(self) -> int:
        """The command line's exit status for this result (0 for a simulation)."""
        return int(self.summary.get("exit_status", 0))

    @cached_property
    def trace(self) -> dict[str, np.ndarray]:
        """The trajectories by trace.csv's column names (:func:`trace_columns`), each (n_steps+1,);
        empty if the run never started."""
        return trace_columns(self._trace)

    def to_pandas(self) -> "pandas.DataFrame":
        """The trace as a DataFrame, one column per trace.csv column (needs pandas)."""
        return _pandas().DataFrame(self.trace)

    def save(self, out, *, plots: bool = True) -> Any:
        """Write the files the command would have written into folder ``out`` (traces, summary.json,
        figures); returns the folder."""
        from pathlib import Path

        from haptic_coop.orchestrator.api.simulate import write_simulation
        from haptic_coop.orchestrator.report.run_files import write_outputs

        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        if self._run is not None:
            written = write_outputs(folder, self._run, plots=plots)
            if not written.ok:
                raise OSError(written.line())
        else:
            write_simulation(folder, self.config, self._trace, self.summary, plots=plots)
        return folder


@dataclass(frozen=True, eq=False)
class Boundary:
    """A stability boundary (:func:`haptic_coop.stability`).

    Attributes
    ----------
    summary : dict
        ``orchestrator stability --json``'s object (docs/outputs.md: "stability").
    """

    summary: dict[str, Any]

    def __repr__(self) -> str:
        return f"Boundary({self.vary!r}, {self.method}, value={self.value}, stable_side={self.stable_side!r})"

    @property
    def vary(self) -> str:
        return self.summary["vary"]

    @property
    def method(self) -> str:
        return self.summary["method"]

    @property
    def value(self) -> float | None:
        """The boundary in the varied key's unit (kg, N/m, ms); None if none was found."""
        return self.summary.get("boundary")

    @property
    def stable_side(self) -> str:
        """``above`` (mass) or ``below`` (stiffness, delay): where the stable values lie."""
        return self.summary["stable_side"]


@dataclass(frozen=True, eq=False)
class SweepResult:
    """A grid of points (:func:`haptic_coop.sweep`).

    Attributes
    ----------
    summary : dict
        ``orchestrator sweep --json``'s object (docs/outputs.md: "sweep"); ``summary["rows"]`` holds
        one dict per point, in grid order (the first key outermost), whatever executor ran them.
    """

    summary: dict[str, Any]

    def __repr__(self) -> str:
        return (
            f"SweepResult({' × '.join(self.keys)}, {self.summary['method']}, {len(self.rows)} points, "
            f"{len(self.failed)} failed)"
        )

    @property
    def rows(self) -> list[dict[str, Any]]:
        return self.summary["rows"]

    @property
    def keys(self) -> list[str]:
        return self.summary["keys"]

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The rows of points that could not be evaluated (each with its ``point_error``)."""
        return [r for r in self.rows if r.get("point_error")]

    def column(self, name: str) -> np.ndarray:
        """One column over the points, as a float array (None → NaN)."""
        if not any(name in r for r in self.rows):
            raise ConfigError(f"column {name!r}: not in this sweep (columns: {list(self.columns)})")
        return np.array([np.nan if r.get(name) is None else r[name] for r in self.rows], dtype=float)

    @property
    def columns(self) -> list[str]:
        return list(dict.fromkeys(k for r in self.rows for k in r))

    def to_pandas(self) -> "pandas.DataFrame":
        """The rows as a DataFrame, one column per key of sweep.csv (needs pandas)."""
        return _pandas().DataFrame(self.rows, columns=self.columns)
