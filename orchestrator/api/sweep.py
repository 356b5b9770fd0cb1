"""``sweep``: any config keys over a grid, each point evaluated by any executor (``orchestrator sweep``)."""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis import sweep as grid_sweep
from haptic_coop.orchestrator.api.config import ConfigSource, config_dict, plain
from haptic_coop.orchestrator.api.errors import Interrupted
from haptic_coop.orchestrator.api.results import SweepResult
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.engine.executors import (
    Outcome,
    SweepInterrupted,
    check_jobs,
    default_jobs,
    run_points,
)
from haptic_coop.orchestrator.engine.launch import ignore_interrupts
from haptic_coop.orchestrator.engine.sweep import METHODS, Point
from haptic_coop.orchestrator.report.folders import output_dir
from haptic_coop.peer.model.params import human_indices

__all__ = ["failed_line", "grid_values", "sweep", "sweep_title"]


def grid_values(vary: Mapping[str, Any]) -> list[tuple[str, list[Any]]]:
    """``{key: values}`` → [(key, [values])], the first key outermost. A value list may be any sequence
    (numpy arrays too), or a ``--vary`` SPEC string (``"0.05:0.2:0.05"``, ``"traditional,averaged"``)."""
    if not isinstance(vary, Mapping) or not vary:
        raise ConfigError(f"vary: a mapping {{config key: values}} with at least one key, got {vary!r}")
    out = []
    for key, values in vary.items():
        if isinstance(values, str):
            listed = grid_sweep.parse_spec(str(key), values)
        elif isinstance(values, Sequence) or hasattr(values, "tolist"):
            listed = plain(list(values))
        else:
            raise ConfigError(f"vary[{key!r}]: a sequence of values or a SPEC string, got {values!r}")
        if not listed:
            raise ConfigError(f"vary[{key!r}]: no values")
        out.append((str(key), listed))
    return out


def _label(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in values.items())


def _write(out: Path, result: dict, title: str) -> list[Path]:
    """sweep.json, sweep.csv and (with at least one row) sweep.png into ``out``."""
    from haptic_coop.orchestrator.report.analysis_plots import boundary_label, plot_grid

    paths = [out / "sweep.json", out / "sweep.csv"]
    columns = list(dict.fromkeys(k for r in result["rows"] for k in r)) or list(result["keys"])
    with open(paths[1], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(result["rows"])
    along = result["boundary_along"]
    label = boundary_label(along) if along else None
    if result["rows"]:
        paths.append(plot_grid(result["rows"], result["keys"], result["metric"], out / "sweep.png", title, label))
    result["files"] = [str(p) for p in paths]
    paths[0].write_text(json.dumps(result, indent=2) + "\n")
    return paths


def sweep(
    config: ConfigSource,
    vary: Mapping[str, Any],
    *,
    method: str = "eigen",
    boundary: str | None = None,
    jobs: int | None = None,
    scheduler: str | None = None,
    out: str | Path | None = None,
    on_point: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> SweepResult:
    """Every combination of the ``vary`` values (the first key outermost), each point validated like
    ``--set`` and evaluated by ``method``.

    Parameters
    ----------
    config : Config, str, os.PathLike or Mapping
        The base config (what :func:`haptic_coop.load_config` accepts).
    vary : Mapping[str, Sequence]
        Config key → its values, e.g. ``{"network.delay_ms": [1, 2, 5], "scheme": ["traditional",
        "averaged"]}``; a value may also be a SPEC string as on the command line (``"1:20:1"``).
    method : {"eigen", "simulate", "lockstep"}
        Per point: the exact verdict (spectral radius ρ), the reference simulation, or a lockstep
        run of the point's N real peer processes.
    boundary : {"svo.mass_kg", "coordination.stiffness"}, optional
        Also the exact stability boundary along this key at every point (kg or N/m).
    jobs : int, optional
        Local worker processes. Default: every core for eigen and simulate points; for lockstep,
        as many runs as the cores allow with N peers each. 1: in this process.
    scheduler : str, optional
        A Dask scheduler's address (``tcp://HOST:PORT``): the points go to that cluster, one task
        each, instead of local workers (needs ``haptic-coop[cluster]``).
    out : str or os.PathLike, optional
        A folder for sweep.json, sweep.csv and sweep.png.
    on_point : callable, optional
        ``on_point(done, total, row)`` after every point (progress).

    Returns
    -------
    SweepResult
        ``rows`` in grid order, whatever the executor (the same rows, bit for bit; lockstep rows'
        ``wall_s`` is a measurement). A point that fails has ``point_error`` and no other columns.

    Raises
    ------
    ConfigError
        A bad key or value at any point (before any point is evaluated), a bad ``jobs``, or a
        scheduler that does not answer (within 5 s).
    Interrupted
        Ctrl-C: ``.result`` is the SweepResult of the points done (also written to ``out``).
    """
    if method not in METHODS:
        raise ConfigError(f"--method: must be one of {list(METHODS)}, got {method!r}")
    if boundary is not None and boundary not in stability.VARIABLES:
        raise ConfigError(f"--boundary: must be one of {list(stability.VARIABLES)}, got {boundary!r}")
    cfg = config_dict(config)
    varies = grid_values(vary)
    grid = grid_sweep.grid(cfg, varies)
    folder = output_dir(out, option="out")
    if jobs is None:
        jobs = default_jobs(method, max(len(c["users"]) for _, c in grid))
    jobs = min(check_jobs(jobs, "jobs"), len(grid))
    points = [Point(i, c, method, boundary) for i, (_, c) in enumerate(grid)]
    keys = [k for k, _ in varies]
    metric = "boundary" if boundary else "delta_final_m" if method != "eigen" else "spectral_radius"
    count = [0]

    def done(o: Outcome) -> None:
        count[0] += 1
        if on_point is not None:
            on_point(count[0], len(points), _row(grid[o.index][0], o))

    start = time.perf_counter()
    interrupted = None
    try:
        outcomes = run_points(points, jobs=jobs, scheduler=scheduler, on_done=done)
    except SweepInterrupted as exc:
        interrupted = exc
        outcomes = [exc.outcomes[i] for i in sorted(exc.outcomes)]
    rows = [_row(grid[o.index][0], o) for o in outcomes]
    result: dict[str, Any] = {
        "method": method,
        "keys": keys,
        "boundary_along": boundary,
        "metric": metric,
        "n_points": len(points),
        "n_failed": sum(1 for r in rows if r.get("point_error")),
        "interrupted": interrupted is not None,
        **_executor(jobs, scheduler),
        "rows": rows,
        "wall_s": time.perf_counter() - start,
    }
    if folder is not None:
        with ignore_interrupts():  # the points are done: a Ctrl-C now must not cost their files
            _write(folder, result, sweep_title(cfg, result))
    swept = SweepResult(summary=result)
    if interrupted is not None:
        raise Interrupted(f"sweep interrupted after {len(rows)} of {len(points)} points", swept) from None
    return swept


def sweep_title(cfg: Mapping[str, Any], summary: Mapping[str, Any]) -> str:
    """The sweep's title (its figure's, its table's): the config, the metric, the keys, the method, N."""
    keys = " × ".join(summary["keys"])
    return f"{cfg['name']}: {summary['metric']} over {keys} ({summary['method']}, N = {len(human_indices(cfg))})"


def _executor(jobs: int, scheduler: str | None) -> dict[str, Any]:
    if scheduler:
        return {"executor": f"dask {scheduler}", "jobs": None}
    return {"executor": "processes" if jobs > 1 else "this process", "jobs": jobs}


def _row(values: Mapping[str, Any], o: Outcome) -> dict[str, Any]:
    if o.error is not None:
        return {**values, "point_error": o.error}
    return {**values, **(o.row or {})}


def failed_line(result: SweepResult) -> str | None:
    """One line on the failed points (None if none failed): how many, and the first one's error."""
    failed = result.failed
    if not failed:
        return None
    first = failed[0]
    shown = _label({k: first[k] for k in result.keys})
    return f"{len(failed)} of {result.summary['n_points']} points failed (first: {shown}: {first['point_error']})"
