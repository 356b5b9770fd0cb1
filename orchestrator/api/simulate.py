"""``simulate``: the in-process reference model alone (``orchestrator simulate``'s computation)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.metrics import delta_live
from haptic_coop.orchestrator.analysis.reference import simulate as reference
from haptic_coop.orchestrator.api.config import ConfigSource, config_dict
from haptic_coop.orchestrator.api.results import Result
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.report.folders import output_dir
from haptic_coop.orchestrator.report.summary import membership_summary, scheme_outputs
from haptic_coop.peer.model.params import n_steps as config_steps

__all__ = ["simulate", "simulation_summary", "write_simulation"]


def simulation_summary(cfg: dict, trace, wall_s: float) -> dict[str, Any]:
    """The simulation's summary (docs/outputs.md, "simulate"): final positions [m] (None: a user
    not live at the end), Δ final over the live ones [m], both stability verdicts (the trace's
    with its basis), the membership phases and events, wall time [s]. No ``config``, no ``files``."""
    try:
        rho = stability.spectral_radius(cfg)
    except ConfigError:  # too long a delay line for a dense eigenvalue solve: no exact verdict
        rho = None
    members = membership_summary(cfg, {})
    live = trace.live[-1]
    with np.errstate(all="ignore"):
        final_delta = float(delta_live(trace.x_copy[-1], trace.viewers[-1]))
        against = stability.window_against(cfg, lockstep=True)  # a simulation steps as lockstep peers do
        if rho is not None:
            stable, basis = stability.trace_verdict(cfg, trace, against=against)
        else:
            stable, basis = not stability.diverges(trace, against=against), ""
        return {
            "name": cfg["name"],
            "scheme": cfg["scheme"],
            "n_users": trace.n_users - trace.servers.size,
            "servers": trace.servers.tolist(),
            "steps": trace.n_steps,
            "duration_s": float(trace.t_s[-1]),
            "delay_steps": stability.max_delay_steps(cfg),
            "positions_final_m": [float(x) if on else None for x, on in zip(trace.x_copy[-1], live, strict=True)],
            "device_positions_final_m": [
                float(x) if on else None for x, on in zip(trace.x_device[-1], live, strict=True)
            ],
            "delta_final_m": final_delta if np.isfinite(final_delta) else None,
            "spectral_radius": rho,
            "stable_eigen": None if rho is None else stability.is_stable(cfg),
            "stable": stable,
            "stable_basis": basis,
            "membership": members,
            **scheme_outputs(cfg, trace),
            "wall_s": wall_s,
        }


def write_simulation(out: Path, cfg: dict, trace, summary: dict[str, Any], *, plots: bool = True) -> list[Path]:
    """trace.npz, trace.csv, positions.png and delta.png (``plots``), then summary.json (the summary
    with ``files`` and ``config``) into ``out``; sets ``summary["files"]``; returns the paths."""
    from haptic_coop.orchestrator.report.atomic import write_text_atomic
    from haptic_coop.orchestrator.report.run_files import figures
    from haptic_coop.orchestrator.report.traces import write_traces

    files = write_traces(out, trace)
    if plots:  # the drawing of run and plot (orchestrator.report.run_files.figures)
        for name, write in figures({**summary, "config": cfg}, trace, []):
            write(out / name)
            files.append(out / name)
    summary["files"] = [str(p) for p in files] + [str(out / "summary.json")]
    body = {k: v for k, v in summary.items() if k != "config"}
    write_text_atomic(out / "summary.json", json.dumps({**body, "config": cfg}, indent=2) + "\n")
    return [*files, out / "summary.json"]


def replayed_devices(cfg: dict) -> dict:
    """The devices a simulation of ``cfg`` reads (peer.device.replay): the recordings of its ``replay``
    users, as the reference takes them. ConfigError for any other driver: a simulation has nobody
    at a real device, and its model's device would not be that user."""
    from haptic_coop.peer.device.replay import recorded_readings
    from haptic_coop.peer.model.params import device_driver, device_indices

    out, rate = {}, float(cfg["rate_hz"])
    for i in device_indices(cfg):
        user = cfg["users"][i]
        if device_driver(user) != "replay":
            raise ConfigError(
                f"users[{i}].device.driver: {device_driver(user)!r} is read from a device; a simulation has none "
                "(replay a recording of it: driver replay)"
            )
        d, rows = user["device"], config_steps(cfg) + 1
        try:
            x, v = recorded_readings(d["source"], i if d.get("source_user") is None else d["source_user"], rate)
        except ValueError as exc:
            raise ConfigError(f"users[{i}].device.{exc}") from None
        out[i] = (_held(x, rows), _held(v, rows))
    return out


def _held(a: np.ndarray, rows: int) -> np.ndarray:
    """``a`` cut or extended to ``rows``, its last value held (as the replay driver holds it)."""
    return a[:rows] if len(a) >= rows else np.concatenate([a, np.full(rows - len(a), a[-1])])


def simulate(config: ConfigSource, *, out: str | Path | None = None, plots: bool = True) -> Result:
    """The reference simulation of ``config``, in this process (no peers, no network: the shim's
    seeded decisions are applied as the peers apply them).

    Parameters
    ----------
    config : Config, str, os.PathLike or Mapping
        What :func:`haptic_coop.load_config` accepts.
    out : str or os.PathLike, optional
        A folder for summary.json, trace.npz, trace.csv and (``plots``) positions.png and delta.png.
        None (default): nothing is written.

    Returns
    -------
    Result
        ``summary`` is summary.json's content (with ``config``); ``trace`` the (n_steps+1,) columns.
    """
    cfg = config_dict(config)
    folder = output_dir(out, option="out")
    start = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore"):
        trace = reference(cfg, devices=replayed_devices(cfg))
    summary = simulation_summary(cfg, trace, time.perf_counter() - start)
    if folder is not None:
        write_simulation(folder, cfg, trace, summary, plots=plots)
    summary["config"] = cfg
    return Result(summary=summary, config=cfg, out=folder, _trace=trace)
