"""summary.json of a distributed run: what ran, how well it kept time, how close it is to the model.

``reference_max_error_m``: largest |x_copy(run) − x_copy(reference)| over every user and step,
the reference being :func:`orchestrator.reference.simulate` with the same seeded shim (and
the same membership schedule, unplanned leaves included).
``replay_max_error_m``: the same against ``simulate(cfg, used_step=<what the peers recorded>)``:
it isolates the arithmetic from the network (≈0 always); the reference error is 0 in lockstep
and whenever no message was late in real time.

``membership``: the planned phases (live users, N_live, copy mass, spectral radius), the
events (joins, leaves, and peers dropped by the survivors) and notes (a phase with fewer
than 2 live users is not coordinated). Positions and Δ are over the users live at the end.

A run in which a peer died (``failed``: {index: {"exit", "exit_how", "last_step", ...}}):
the trace runs to the survivors' last step, the dead peer's columns are NaN after its last
collected row. Every survivor dropped it from an update of its own (``leaves``: lockstep,
the first update needing a state the dead peer never sent; realtime, the first update after
it heard), and both the reference and the replay follow those leaves, so
``reference_max_error_m`` is 0 for a lockstep run; errors are taken over the recorded
entries (the dead peer's rows after its last chunk are missing; in the replay they are
filled from the seeded schedule). ``stable`` is judged on the survivors.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from haptic_coop.network.wire.control import SITE_COLUMNS, drops_of
from haptic_coop.orchestrator.analysis.metrics import delta_live
from haptic_coop.orchestrator.analysis.reference import Trace, recorded_devices, simulate, usable_steps
from haptic_coop.orchestrator.analysis.stability import phase_verdicts, trace_verdict, window_against
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.divergence import DIVERGED_M, beyond, first_divergence
from haptic_coop.peer.model.membership import membership, notes
from haptic_coop.peer.model.params import human_indices, server_indices
from haptic_coop.peer.model.params import n_steps as config_steps

PEER_FIELDS = (
    "steps",
    "deadline_misses",
    "lateness_us_p50",
    "lateness_us_p99",
    "lateness_us_max",
    "messages_sent",
    "messages_received",
    "batches_sent",
    "peak_rss_kb",  # the peer process's peak resident memory [kB]
    "orchestrator_absent_s",  # how long the orchestrator's token was away, in all [s]
    "cpu_us_per_step",
    "work_us_p50",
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


def run_stable(cfg: dict, trace: Trace, drops=None) -> tuple[bool, str]:
    """The run's verdict from its own trace (orchestrator.analysis.stability.trace_verdict), and its basis.

    Lockstep with constant delays obeys the model's homogeneous dynamics exactly, so the
    sharp test applies (last window against the middle one); realtime is kicked by late
    messages, and jitter or loss kick a lockstep run too (an older neighbour state, at any
    step), so there the last window is compared with the whole history instead.
    """
    against = window_against(cfg, lockstep=cfg.get("clock", "realtime") == "lockstep")
    with np.errstate(over="ignore", invalid="ignore"):
        return trace_verdict(cfg, trace, against=against, drops=drops)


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
    drops = drops_of(r.stats for r in results if r is not None)
    summary: dict[str, Any] = {
        "run_id": run_id,
        "config": cfg,
        "clock": cfg.get("clock", "realtime"),
        "n_users": len(human_indices(cfg)),
        "servers": server_indices(cfg),
        "steps": steps,
        "n_steps_planned": config_steps(cfg),
        "wall_s": wall_s,
        "interrupted": bool(interrupted),
        "error": error,
        "failed_peers": sorted(failed),
        "membership": membership_summary(cfg, drops),
        "leaves": leaves(drops),
    }
    if trace is not None and steps > 0 and failed:
        summary.update(compare_with_failures(cfg, trace, steps, results, failed, drops))
    elif trace is not None and steps > 0:
        summary.update(compare_with_model(cfg, trace, steps, drops))
    else:
        summary.update(
            stable=False,
            delta_final_m=None,
            positions_final_m=None,
            reference_max_error_m=None,
            replay_max_error_m=None,
            diverged=None,
        )
    summary["peers"], summary["links"], summary["rejected"] = peer_entries(
        len(cfg["users"]), results, exit_codes, failed, pids or {}
    )
    total = sum(p["steps"] or 0 for p in summary["peers"])
    misses = sum(p["deadline_misses"] or 0 for p in summary["peers"])
    summary["deadline_miss_rate"] = misses / total if total else None
    return summary


def membership_summary(cfg: dict, drops: dict[tuple[int, int], int]) -> dict[str, Any]:
    """The planned phases with their verdicts, every join, leave and drop, and the notes on lone users."""
    rate = float(cfg["rate_hz"])
    mem = membership(cfg, drops)
    try:
        phases = phase_verdicts(cfg)
    except ConfigError as exc:  # too long a delay line for the eigenvalues: the phases without them
        phases = [
            {"start_step": p.start, "live": list(p.live), "note": str(exc)} for p in mem.phases(config_steps(cfg))
        ]
    events = []
    for i, (j, lv) in enumerate(zip(mem.joins, mem.leaves, strict=True)):
        if j > 0:
            events.append({"user": i, "what": "join", "step": j, "t_s": j / rate})
        if lv <= config_steps(cfg):
            events.append({"user": i, "what": "leave", "step": lv, "t_s": lv / rate})
    for (viewer, site), f in sorted(drops.items()):
        events.append({"user": site, "what": "dropped", "by": viewer, "from_step": f, "t_s": (f - 1) / rate})
    return {
        "phases": phases,
        "events": sorted(events, key=lambda e: (e.get("step", e.get("from_step", 0)), e["user"])),
        "notes": notes(mem.phases(config_steps(cfg)), rate),
    }


def leaves(drops: dict[tuple[int, int], int]) -> list[dict[str, Any]]:
    """Unplanned leaves: per dead peer, the first update each survivor ran without it, and the
    common step when they agree (every site switched together)."""
    out = []
    for site in sorted({s for _, s in drops}):
        by = {viewer: f for (viewer, s), f in sorted(drops.items()) if s == site}
        common = set(by.values())
        out.append(
            {
                "peer": site,
                "from_step": next(iter(common)) if len(common) == 1 else None,
                "from_step_by_survivor": {str(v): f for v, f in by.items()},
            }
        )
    return out


def final_positions(trace: Trace) -> dict[str, Any]:
    """Final copy and device positions [m] (None for a user not live at the end) and Δ over the live ones."""
    live = trace.live[-1]
    d = float(delta_live(trace.x_copy[-1], trace.viewers[-1]))
    return dict(
        delta_final_m=d if np.isfinite(d) else None,
        positions_final_m=[float(x) if on else None for x, on in zip(trace.x_copy[-1], live, strict=True)],
        device_positions_final_m=[float(x) if on else None for x, on in zip(trace.x_device[-1], live, strict=True)],
    )


def divergence(cfg: dict, trace: Trace, model: Trace) -> dict[str, Any] | None:
    """Where the run's copies diverged (peer.model.divergence), and where the model's did over the
    same steps (``model``: the replay of what the peers used, the reference itself in lockstep);
    None if the run did not."""
    k = first_divergence(trace.x_device, trace.x_copy, trace.live)
    if k is None:
        return None
    mine = trace.live[k] & beyond(trace.x_device[k], trace.x_copy[k])
    return {
        "step": k,
        "t_s": k / float(cfg["rate_hz"]),
        "users": [int(i) for i in np.flatnonzero(mine)],
        "model_step": first_divergence(model.x_device, model.x_copy, model.live),
        "bound_m": DIVERGED_M,
    }


def compare_with_model(cfg: dict, trace: Trace, steps: int, drops=None) -> dict[str, Any]:
    """Final state, Δ and the errors against the seeded reference and against the replay of what was used."""
    devices = recorded_devices(cfg, trace)  # a read device is the model's input: what the run read
    ref = simulate(cfg, n_steps=steps, drops=drops, devices=devices)
    late = int(np.sum(trace.used_step != ref.used_step))
    # The simulator is deterministic: a replay of the seeded used steps is the reference itself.
    replay = ref if late == 0 else simulate(cfg, used_step=trace.used_step, n_steps=steps, drops=drops, devices=devices)
    stable, basis = run_stable(cfg, trace, drops)
    ref_final = final_positions(ref)
    return dict(
        **scheme_outputs(cfg, replay),
        stable=stable,
        stable_basis=basis,
        **final_positions(trace),
        delta_reference_final_m=ref_final["delta_final_m"],
        reference_positions_final_m=ref_final["positions_final_m"],
        reference_max_error_m=max_error(trace.x_copy, ref.x_copy),
        replay_max_error_m=max_error(trace.x_copy, replay.x_copy),
        used_step_differences=late,  # entries where a peer used another state than the seeded shim says
        diverged=divergence(cfg, trace, replay),
    )


def scheme_outputs(cfg: dict, replay: Trace) -> dict[str, Any]:
    """What the config's scheme adds to the summary (``outputs``: wave's energy ledger), from the
    replay of what the peers used (equal to the run to the bit: ``replay_max_error_m``)."""
    scheme = schemes.get(cfg["scheme"])
    return scheme.outputs(cfg, replay, usable_steps(cfg)) if hasattr(scheme, "outputs") else {}


def compare_with_failures(
    cfg: dict, trace: Trace, steps: int, results: list, failed: dict[int, dict], drops: dict
) -> dict:
    """As :func:`compare_with_model` for a run in which peers died (module docstring), over the recorded entries."""
    n = len(cfg["users"])
    alive = [i for i in range(n) if i not in failed]
    devices = recorded_devices(cfg, trace)
    ref = simulate(cfg, n_steps=steps, drops=drops, devices=devices)
    used = trace.used_step.copy()
    recorded = np.ones(trace.x_copy.shape, bool)  # the dead peers' rows after their last chunk are missing
    for i in failed:
        r = results[i] if i < len(results) else None
        have = 0 if r is None else min(len(r.arrays["x_copy"]), steps + 1)
        used[have:, i, :] = ref.used_step[have:, i, :]
        recorded[have:, i] = False
    replay = simulate(cfg, used_step=used, n_steps=steps, drops=drops, devices=devices)
    if replay.sent is not None:  # a dead peer sent nothing after its last collected row
        for i in failed:
            r = results[i] if i < len(results) else None
            have = 0 if r is None else min(len(r.arrays["x_copy"]), steps + 1)
            replay.sent[have:, i, :] = 0.0
    sub = Trace(
        **{
            k: (v[:, alive] if k in (*SITE_COLUMNS, "live") else v)
            for k, v in trace.arrays().items()
            if k not in ("used_step", "servers")
        },
        used_step=trace.used_step[:, alive][:, :, alive],
    )
    stable, basis = run_stable(cfg, sub, drops) if alive else (False, "no survivor")
    final = final_positions(trace)
    return dict(
        **scheme_outputs(cfg, replay),
        stable=stable,
        stable_basis=basis,
        **final,
        delta_reference_final_m=None,
        reference_positions_final_m=None,
        reference_max_error_m=max_error(trace.x_copy, ref.x_copy, recorded),
        reference_note=f"peers {sorted(failed)} failed: the reference and the replay follow the survivors' "
        "leaves (each survivor's first update without the dead peer), over the recorded entries",
        replay_max_error_m=max_error(trace.x_copy, replay.x_copy, recorded),
        used_step_differences=int(np.sum((trace.used_step != ref.used_step)[:, alive])),
        diverged=divergence(cfg, trace, replay),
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
            # the peer's own pid from its trace (an ssh peer's is not the launched ssh client's); from rows
            # alone, the pid a status said is not believed over the process launched here
            own = r.stats.get("pid")
            entry["pid"] = (pids.get(i) or own) if r.stats.get("from_rows_only") else (own or pids.get(i))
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
