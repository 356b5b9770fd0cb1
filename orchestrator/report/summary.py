"""summary.json of a distributed run: what ran, how well it kept time, how close it is to the model.

``reference_max_error_m``: largest |x_copy(run) − x_copy(reference)| over every user and step,
the reference being :func:`orchestrator.reference.simulate` with the same seeded shim.
``replay_max_error_m``: the same against ``simulate(cfg, used_step=<what the peers recorded>)``:
it isolates the arithmetic from the network (≈0 always); the reference error is 0 in lockstep
and whenever no message was late in real time.

A run in which a peer died (``failed``: {index: {"exit", "exit_how", "last_step", ...}}):
the trace runs to the survivors' last step, the dead peer's columns are NaN after its last
collected row; ``reference_max_error_m`` is null (the seeded reference does not model the
failure: ``reference_note`` says so) and ``replay_max_error_m`` compares with a replay of
the recorded used steps (the survivors held the dead peer's last state, which the replay
reproduces; the dead peer's own rows after its death are filled from the seeded schedule
and not compared), over the entries that exist. ``stable`` is judged on the survivors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from network.wire.control import SITE_COLUMNS
from orchestrator.analysis.metrics import delta
from orchestrator.analysis.reference import Trace, scheduled_used_steps, simulate
from orchestrator.analysis.stability import diverges
from peer.model.params import n_steps as config_steps

PEER_FIELDS = (
    "steps",
    "deadline_misses",
    "lateness_us_p50",
    "lateness_us_p99",
    "lateness_us_max",
    "messages_sent",
    "messages_received",
)


def max_error(a: np.ndarray, b: np.ndarray, recorded: np.ndarray | None = None) -> float | None:
    """Largest |a - b| [m] over the ``recorded`` entries (default: all); None if there are none.

    Equal values count 0, the non-finite ones of a diverged run included (inf = inf,
    NaN = NaN: the reference computes them too); any other non-finite difference is inf,
    never skipped.
    """
    recorded = np.ones(a.shape, bool) if recorded is None else recorded
    if not recorded.any():
        return None
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.abs(a - b)
    d[(a == b) | (np.isnan(a) & np.isnan(b))] = 0.0
    d[np.isnan(d)] = np.inf
    return float(d[recorded].max())


def run_stable(trace: Trace, clock: str) -> bool:
    """The run's verdict from its own trace (orchestrator.stability.diverges).

    Lockstep obeys the model's homogeneous dynamics exactly, so the sharp test applies
    (last window against the middle one); realtime is kicked by late messages, so its last
    window is compared with the whole history instead.
    """
    return not diverges(trace, against="middle" if clock == "lockstep" else "history")


def build(
    cfg: dict,
    trace: Trace | None,
    steps: int,
    results: list,
    exit_codes: dict[int, int | None],
    wall_s: float,
    run_id: str,
    interrupted: bool = False,
    error: str | None = None,
    failed: dict[int, dict] | None = None,
    pids: dict[int, int | None] | None = None,
) -> dict[str, Any]:
    """summary.json's content. ``trace`` None: the run never started (no peer result);
    ``pids``: the launched processes' ids (a peer that returned no result still has one)."""
    failed = dict(failed or {})
    steps = steps if trace is not None else 0
    summary: dict[str, Any] = {
        "run_id": run_id,
        "config": cfg,
        "clock": cfg.get("clock", "realtime"),
        "n_users": len(cfg["users"]),
        "steps": steps,
        "n_steps_planned": config_steps(cfg),
        "wall_s": wall_s,
        "interrupted": bool(interrupted),
        "error": error,
        "failed_peers": sorted(failed),
    }
    if trace is not None and steps > 0 and failed:
        summary.update(compare_with_failures(cfg, trace, steps, results, failed))
    elif trace is not None and steps > 0:
        summary.update(compare_with_model(cfg, trace, steps))
    else:
        summary.update(
            stable=False,
            delta_final_m=None,
            positions_final_m=None,
            reference_max_error_m=None,
            replay_max_error_m=None,
        )
    summary["peers"], summary["links"], summary["rejected"] = peer_entries(
        len(cfg["users"]), results, exit_codes, failed, pids or {}
    )
    total = sum(p["steps"] or 0 for p in summary["peers"])
    misses = sum(p["deadline_misses"] or 0 for p in summary["peers"])
    summary["deadline_miss_rate"] = misses / total if total else None
    return summary


def compare_with_model(cfg: dict, trace: Trace, steps: int) -> dict[str, Any]:
    """Final state, Δ and the errors against the seeded reference and against the replay of what was used."""
    ref = simulate(cfg, n_steps=steps)
    late = int(np.sum(trace.used_step != ref.used_step))
    # The simulator is deterministic: a replay of the seeded used steps is the reference itself.
    replay = ref if late == 0 else simulate(cfg, used_step=trace.used_step, n_steps=steps)
    return dict(
        stable=run_stable(trace, cfg.get("clock", "realtime")),
        delta_final_m=float(delta(trace.x_copy[-1])),
        delta_reference_final_m=float(delta(ref.x_copy[-1])),
        positions_final_m=[float(x) for x in trace.x_copy[-1]],
        device_positions_final_m=[float(x) for x in trace.x_device[-1]],
        reference_positions_final_m=[float(x) for x in ref.x_copy[-1]],
        reference_max_error_m=max_error(trace.x_copy, ref.x_copy),
        replay_max_error_m=max_error(trace.x_copy, replay.x_copy),
        used_step_differences=late,  # entries where a peer used another state than the seeded shim says
    )


def compare_with_failures(cfg: dict, trace: Trace, steps: int, results: list, failed: dict[int, dict]) -> dict:
    """As :func:`compare_with_model` for a run in which peers died (module docstring): replay only."""
    n = len(cfg["users"])
    alive = [i for i in range(n) if i not in failed]
    used = trace.used_step.copy()
    sched = scheduled_used_steps(cfg, steps)
    recorded = np.ones(trace.x_copy.shape, bool)  # the dead peers' rows after their last chunk are missing
    for i in failed:
        r = results[i] if i < len(results) else None
        have = 0 if r is None else min(len(r.arrays["x_copy"]), steps + 1)
        used[have:, i, :] = sched[have:, i, :]
        recorded[have:, i] = False
    replay = simulate(cfg, used_step=used, n_steps=steps)
    sub = Trace(
        **{k: (v[:, alive] if k in SITE_COLUMNS else v) for k, v in trace.arrays().items() if k != "used_step"},
        used_step=trace.used_step[:, alive][:, :, alive],
    )
    return dict(
        stable=bool(alive) and run_stable(sub, cfg.get("clock", "realtime")),
        delta_final_m=float(delta(trace.x_copy[-1, alive])) if len(alive) > 1 else None,
        delta_reference_final_m=None,
        positions_final_m=[None if i in failed else float(trace.x_copy[-1, i]) for i in range(n)],
        device_positions_final_m=[None if i in failed else float(trace.x_device[-1, i]) for i in range(n)],
        reference_positions_final_m=None,
        reference_max_error_m=None,
        reference_note=f"peers {sorted(failed)} failed: the seeded reference does not model the failure; "
        "replay_max_error_m compares with a replay of the recorded used steps "
        "(the dead peer's last state held), over the recorded entries",
        replay_max_error_m=max_error(trace.x_copy, replay.x_copy, recorded),
        used_step_differences=None,
    )


def peer_entries(
    n: int, results: list, exit_codes: dict, failed: dict[int, dict], pids: dict
) -> tuple[list, list, dict]:
    """(peers, links, rejected) of summary.json from each of the ``n`` peers' result and how its process ended."""
    peers, links, rejected = [], [], {}
    for i in range(n):
        r = results[i] if i < len(results) else None
        entry: dict[str, Any] = {"index": i}
        if r is not None:
            entry["pid"] = r.stats.get("pid") or pids.get(i)
            entry.update({k: r.stats.get(k) for k in PEER_FIELDS})
            entry["wall_s"] = r.stats.get("wall_s")
            for link in r.links:
                links.append({"dst": i, **link} if "dst" not in link else link)
            if r.rejected:
                rejected[str(i)] = r.rejected
        else:
            entry.update({"pid": pids.get(i), **{k: None for k in PEER_FIELDS}})
        entry["exit"] = exit_codes.get(i)
        entry["failed"] = i in failed
        if i in failed:
            entry.update(failed[i])  # exit (status; -N: killed by signal N), exit_how, last_step, ...
        peers.append(entry)
    return peers, links, rejected
