"""``run``: N real peer processes over Zenoh, checked against the model (``orchestrator run``'s computation)."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from haptic_coop.orchestrator.api.config import ConfigSource, config_dict, load_config
from haptic_coop.orchestrator.api.errors import UnstableConfig, error_for
from haptic_coop.orchestrator.api.results import Result
from haptic_coop.orchestrator.engine.host import capacity_warning
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.orchestrator.report.folders import output_dir
from haptic_coop.orchestrator.report.health import DEFAULT_MAX_MISS_RATE

__all__ = ["degraded_line", "execute_run", "preflight_check", "run", "write_run"]


def preflight_check(cfg: dict, *, allow_unstable: bool = False) -> Any:
    """The exact verdict before launching (orchestrator.analysis.preflight): :class:`UnstableConfig`
    for an unstable config unless ``allow_unstable``; the Preflight otherwise (into summary.json)."""
    from haptic_coop.orchestrator.analysis.preflight import preflight

    check = preflight(cfg)
    if check.stable is False and not allow_unstable:
        raise UnstableConfig(f"{check.line()}; --allow-unstable runs it anyway", check)
    return check


def execute_run(cfg: dict, *, run_id: str, out: Path | None, **options: Any) -> Any:
    """The run (orchestrator.engine.run.execute, whose ``options`` these are: join_timeout_s,
    external, announce, on_progress, max_miss_rate), its peers' logs and credentials in ``out``."""
    from haptic_coop.orchestrator.engine.run import execute

    return execute(cfg, run_id=run_id, log_dir=None if out is None else out / "logs", run_dir=out, **options)


def write_run(out: Path, res: Any, *, run_id: str, plots: bool = True) -> Any:
    """The run's files into ``out`` (figures unless ``plots`` is off; a partial run's say so); what
    cannot be written there goes to a folder in the temporary directory (orchestrator.report.run_files)."""
    from haptic_coop.orchestrator.engine.launch import ignore_interrupts
    from haptic_coop.orchestrator.report.run_files import write_outputs

    with ignore_interrupts():
        return write_outputs(
            out,
            res,
            plots=plots,
            fallback=Path(tempfile.gettempdir()) / f"haptic-coop-{run_id}",
        )


def degraded_line(summary: Mapping[str, Any]) -> str | None:
    """One line when the machine could not keep up (summary.json's health), else None."""
    h = summary.get("health") or {}
    if h.get("verdict") != "degraded":
        return None
    return "degraded run (the machine could not keep up): " + "; ".join(h.get("reasons") or [])


def run(
    config: ConfigSource,
    *,
    clock: str | None = None,
    out: str | Path | None = None,
    hosts: Sequence[Mapping[str, Any]] | None = None,
    strict: bool = False,
    max_miss_rate: float = DEFAULT_MAX_MISS_RATE,
    plots: bool = True,
    allow_unstable: bool = False,
    on_progress: Callable[[dict[int, dict]], None] | None = None,
    announce: Callable[[str], None] | None = None,
) -> Result:
    """One distributed run: the config's N peer processes over Zenoh, their traces collected and
    checked against the reference model, no process left behind.

    Parameters
    ----------
    config : Config, str, os.PathLike or Mapping
        What :func:`haptic_coop.load_config` accepts.
    clock : {"realtime", "lockstep"}, optional
        Overrides the config's ``clock``: 1 kHz wall-clock loops, or steps in lockstep (a result
        equal to the reference bit for bit).
    out : str or os.PathLike, optional
        The run's folder (summary.json, traces, timing.npz, figures, logs/). None: nothing is
        written (``Result.save(folder)`` writes it later).
    hosts : sequence of mappings, optional
        Overrides the config's ``hosts`` (where each peer runs: local, netns, ssh).
    strict : bool
        Raise :class:`DegradedRun` for a realtime run whose machine could not keep up
        (``--strict``); otherwise such a run returns and says so in ``result.health``.
    max_miss_rate : float
        The share of missed deadlines or late messages above which a realtime run is degraded.
    allow_unstable : bool
        Run a config that the exact analysis finds unstable (its copies diverge) instead of
        raising :class:`UnstableConfig`.
    on_progress : callable, optional
        Called ~20 times a second with every peer's newest status, {index: status}.
    announce : callable, optional
        Called with the run's header line before the peers start: ``run <id>: orchestrator on
        <endpoints>; credentials <path>`` (what a lab's own observer needs: docs/wire.md).

    Returns
    -------
    Result
        ``summary`` is summary.json's content; ``trace`` the collected columns.

    Raises
    ------
    ConfigError
        Bad input (nothing started); :class:`UnstableConfig` (a ConfigError) for an unstable config.
    RunNotMade, PeerFailed, DegradedRun, InvalidResult, WriteFailed
        Where the command would exit 1, 3, 4, 5, 6; each carries ``.result`` and ``.exit_status``.
    Interrupted
        Ctrl-C: the peers were stopped; ``.result`` holds what was collected.
    """
    from haptic_coop.orchestrator.engine.run import new_run_id

    overrides: dict[str, Any] = {}
    if clock is not None:
        overrides["clock"] = clock
    if hosts is not None:
        overrides["hosts"] = list(hosts)
    cfg = config_dict(load_config(config, overrides) if overrides else config)
    check = preflight_check(cfg, allow_unstable=allow_unstable)
    if crowded := capacity_warning(cfg):
        warnings.warn(crowded, RuntimeWarning, stacklevel=2)
    run_id = new_run_id(cfg)
    folder = output_dir(out, option="out")
    res = execute_run(
        cfg, run_id=run_id, out=folder, on_progress=on_progress, max_miss_rate=max_miss_rate, announce=announce
    )
    res.summary["preflight"] = check.as_dict()
    written = None if folder is None else write_run(folder, res, run_id=run_id, plots=plots)
    result = Result(summary=res.summary, config=cfg, out=folder, _trace=res.trace, _run=res)
    status = int(res.summary["exit_status"])
    message = res.summary.get("error") or ""
    if status == ExitStatus.WRITE_FAILED and written is not None:
        message = written.line()
    elif status == ExitStatus.OK and strict and (line := degraded_line(res.summary)):
        status, message = ExitStatus.DEGRADED, line
    elif status == ExitStatus.INTERRUPTED:
        message = "interrupted: the peers were stopped; what was collected is in .result"
    err = error_for(status, message or f"exit status {status}", result)
    if err is not None:
        raise err
    return result
