"""`orchestrator run CONFIG`: N peer processes over Zenoh, traces collected, checked against the model.

The run itself is orchestrator.api.run (the engine's execute, then the files); this module parses, shows the live view
(orchestrator.cli.live), writes the files (orchestrator.report.run_files) and prints the table.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Sequence

from haptic_coop.network.wire.control import PeerExit
from haptic_coop.orchestrator.api.run import degraded_line, execute_run, preflight_check, write_run
from haptic_coop.orchestrator.cli.common import console, load_config, output_dir, print_json, print_table, quiet
from haptic_coop.orchestrator.cli.live import MISSES_COLUMN, LiveView
from haptic_coop.orchestrator.engine.host import capacity_warning
from haptic_coop.orchestrator.engine.launch import ignore_interrupts, install_signal_handlers, take_held_interrupt
from haptic_coop.orchestrator.engine.run import new_run_id
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.peer.model.membership import membership
from haptic_coop.peer.model.params import n_steps as config_steps
from haptic_coop.peer.model.params import server_indices


def _num(value, spec: str, unit: str = "") -> str:
    return "-" if value is None else f"{format(value, spec)}{unit}"


def peer_exit_text(p: dict) -> str:
    """What happened to a peer (summary.json's ``outcome``; orchestrator.report.outcome), with its exit
    status where it is not 0; for a summary written before outcomes existed, how it ended."""
    rc = p.get("exit")
    if p.get("outcome"):
        return p["outcome"] if rc in (0, None) or p.get("failed") else f"{p['outcome']}; exit {_exit_name(rc)}"
    return str(p["exit_how"]).split(":")[0] if p.get("exit_how") else _exit_name(rc)


def _exit_name(rc: int | None) -> str:
    """A peer's exit status by name (network.wire.control.PeerExit), or the signal that killed it."""
    if rc is None:
        return "-"
    if rc < 0:
        return f"killed by signal {-rc}"
    try:
        return f"{rc} ({PeerExit(rc).name.lower()})"
    except ValueError:
        return str(rc)


def print_summary(s: dict, out: Path | None, overrides: Sequence[str] = ()) -> None:
    """The run's table (:func:`run_table`) and the lines under it."""
    if s.get("interrupted") and not s.get("steps"):
        saved = out is not None and not s.get("write_error")
        where = f"; the summary and the peers' logs are in {out}/" if saved else ""
        console().print(f"interrupted before the first step: nothing was collected{where}")
        return
    t = run_table(s, overrides)
    print_table(t)
    con = console()
    d = s.get("delta_final_m")
    div = s.get("diverged")
    verdict_text = "no" if not s.get("stable") else "yes"
    if div:
        verdict_text = f"no, diverged at step {div['step']} ({div['t_s']:g} s)"
    elif s.get("interrupted"):
        verdict_text += f" (over the {s['steps']} step{'' if s['steps'] == 1 else 's'} collected)"
    con.print(
        f"stable: {verdict_text}   Δ final: {_num(d, '.4g', ' m')}   "
        f"max |x_O − reference|: {_num(s.get('reference_max_error_m'), '.3g', ' m')}   "
        f"max |x_O − replay|: {_num(s.get('replay_max_error_m'), '.3g', ' m')}"
    )
    for line in summary_notes(s):
        con.print(line)
    if out is not None and not s.get("write_error"):
        con.print(f"written to {out}/")


def run_table(s: dict, overrides: Sequence[str] = ()):
    """Per user the final copy position beside the model's, timing (realtime only) and what happened
    to it. At 80 columns the two positions stay whole (they are what is compared): the timing
    headers wrap, the lateness percentiles share a column, the outcome folds."""
    from rich.table import Table

    realtime = s["clock"] == "realtime"
    title = f"{s['config'].get('name')}: {s['clock']}, {_peers_text(s)}, {s['steps']} steps in {s['wall_s']:.2f} s"
    if overrides:  # the config's name alone would hide what was changed
        title += " (" + ", ".join(f"--set {o}" for o in overrides) + ")"
    t = Table(title=title)
    t.add_column("user", justify="right", no_wrap=True)
    for col in ("x_O final\n[m]", "reference\nx_O [m]"):  # a server's row: its object
        t.add_column(col, justify="right", no_wrap=True, min_width=9)
    if realtime:
        t.add_column(MISSES_COLUMN, justify="right", max_width=8)
        t.add_column("lateness p50/p99/max [µs]", justify="right", max_width=11, overflow="fold")
    t.add_column("outcome", justify="left", overflow="fold", ratio=1, min_width=10)
    nodes = len(s["peers"])
    ref = s.get("reference_positions_final_m") or [None] * nodes
    pos = s.get("positions_final_m") or [None] * nodes
    servers = set(s.get("servers") or ())
    for p in s["peers"]:
        i = p["index"]
        cells = [f"{i} (server)" if i in servers else str(i), _num(pos[i], ".5f"), _num(ref[i], ".5f")]
        if realtime:
            late = [_num(p.get(f"lateness_us_{q}"), ".0f") for q in ("p50", "p99", "max")]
            cells += [_num(_share(p.get("deadline_misses"), p.get("steps")), ".2f"), "/".join(late)]
        t.add_row(*cells, peer_exit_text(p))
    return t


def _share(misses: int | None, steps: int | None) -> float | None:
    """Missed deadlines as a percentage of the updates run."""
    return None if misses is None or not steps else 100.0 * misses / steps


def _peers_text(s: dict) -> str:
    servers = len(s.get("servers") or ())
    if not servers:
        return f"{s['n_users']} peers"
    return f"{s['n_users']} users and {'a server' if servers == 1 else f'{servers} servers'}"


def summary_notes(s: dict) -> list[str]:
    """The lines under the run's table: why it departs from the model, rounding, membership,
    stragglers, pauses, interruption, error."""
    lines = [cause] if (cause := deviation_cause(s)) else []
    if div := s.get("diverged"):
        ref = div.get("model_step")
        model = f"the model diverges at step {ref} too" if ref == div["step"] else f"the model's step: {ref}"
        lines.append(
            f"diverged at step {div['step']} ({div['t_s']:g} s): users {div['users']} past |x| = {div['bound_m']:g} m, "
            f"where the run was stopped ({model})"
        )
    if s.get("reference_note"):
        lines.append(s["reference_note"])
    for note in rounding_notes(s["config"]):
        lines.append(note)
    for e in (s.get("membership") or {}).get("events", []):
        if e["what"] in ("join", "leave"):
            lines.append(f"user {e['user']} {e['what']}s at step {e['step']} ({e['t_s']:g} s)")
    for note in (s.get("membership") or {}).get("notes", []):
        lines.append(f"note: {note}")
    for leave in s.get("leaves") or []:
        by = ", ".join(f"peer {r} from {f}" for r, f in leave["from_step_by_survivor"].items())
        lines.append(f"peer {leave['peer']} dropped by the survivors: {by}")
    if s.get("stragglers"):
        shares = ", ".join(
            f"peer {j} ({s['peers'][j]['waited_for_share']:.0%} of the others' time)" for j in s["stragglers"]
        )
        lines.append(f"stragglers (the others waited for them): {shares}")
    if s.get("orchestrator_pauses_s"):
        lines.append(f"the orchestrator was paused for {', '.join(f'{x:.1f}' for x in s['orchestrator_pauses_s'])} s")
    if s.get("interrupted"):
        lines.append("interrupted: a partial run, what was collected is written")
    if s.get("error"):
        lines.append(f"error: {s['error']}")
    return lines


def deviation_cause(s: dict) -> str | None:
    """Why a realtime run departs from the model, in numbers: the used states that were older than the
    model's (messages that missed their step), against an exact replay of what the peers used."""
    err, differ = s.get("reference_max_error_m"), s.get("used_step_differences")
    if s.get("clock") != "realtime" or not err or not differ:
        return None
    late = sum(int(link.get("late_by_transport") or 0) for link in s.get("links") or [])
    return (
        f"the run departs from the model by up to {err:.3g} m because {late} state messages missed the step "
        f"they were due at, so in {differ} places peers used older neighbour states than the model; the replay "
        f"of what they did use is exact to {_num(s.get('replay_max_error_m'), '.3g', ' m')}"
    )


def write_error_lines(s: dict, written) -> list[str]:
    """What could not be written, and, when the result could not be trusted either (exit 6 replaces
    5 and 3), why: a lost row must not hide behind a full disk (issue 24's campaign)."""
    if written.ok:
        return []
    lines = [f"orchestrator run: error: {written.line()}"]
    problems = (s.get("verdict") or {}).get("problems") or []
    if problems:
        lines.append("orchestrator run: and the result cannot be trusted: " + "; ".join(p["detail"] for p in problems))
    elif s.get("failed_peers"):
        lines.append(f"orchestrator run: and peers {s['failed_peers']} failed: {s.get('error')}")
    return lines


def health_warning(s: dict) -> str | None:
    """One line when the machine could not keep up (summary.json's health), else None."""
    line = degraded_line(s)
    return None if line is None else f"warning: {line}"


def rounding_notes(cfg: dict) -> list[str]:
    """A line for every link delay that is not a whole number of steps (the shim rounds it)."""
    rate = float(cfg["rate_hz"])
    delays = {float(cfg["network"]["delay_ms"])} | {
        float(x["delay_ms"]) for x in cfg["network"].get("links") or [] if x.get("delay_ms") is not None
    }
    notes = []
    for d in sorted(delays):
        steps = d * rate / 1000.0
        if abs(steps - round(steps)) > 1e-9 or steps < 1:
            used = max(1, round(steps))
            notes.append(
                f"note: a delay of {d:g} ms is {steps:g} steps at {rate:g} Hz; "
                f"states are used {used} step(s) ({used * 1000 / rate:g} ms) after they were computed"
            )
    return notes


def command(args) -> int:
    cfg = load_config(args, clock=getattr(args, "clock", None))
    check = preflight_check(cfg, allow_unstable=args.allow_unstable)
    if (crowded := capacity_warning(cfg)) and not quiet(args):
        print(f"warning: {crowded}", file=sys.stderr)
    run_id = new_run_id(cfg)
    out = output_dir(args.out, Path("runs") / run_id)
    assert out is not None
    install_signal_handlers()
    external = [int(x) for x in str(getattr(args, "remote", "") or "").split(",") if x.strip()]
    view = LiveView(
        not quiet(args) and sys.stderr.isatty(),
        len(cfg["users"]),
        config_steps(cfg),
        cfg.get("clock", "realtime"),
        table=not getattr(args, "no_live", False),
        servers=tuple(server_indices(cfg)),
        schedule=tuple(zip(membership(cfg).joins, membership(cfg).leaves, strict=True)),
    )
    try:
        res = execute_run(
            cfg,
            run_id=run_id,
            out=out,
            join_timeout_s=300.0 if external else 30.0,
            external=external,
            # the run's header (id, endpoints) and how to start the --remote peers; --quiet keeps the latter
            announce=None if quiet(args) and not external else lambda text: print(text, file=sys.stderr),
            on_progress=view.update,
            max_miss_rate=args.max_miss_rate,
        )
    except BaseException:
        view.close()
        raise
    with ignore_interrupts():  # from the run's end to its files written: a Ctrl-C then must not cost them
        view.close()
        res.summary["preflight"] = check.as_dict()
        written = write_run(out, res, run_id=run_id, plots=not getattr(args, "no_plots", False))
        if args.json:
            print_json(res.summary)
        elif not quiet(args):
            print_summary(res.summary, out, args.overrides)
    if take_held_interrupt():
        print("orchestrator run: note: interrupted after the run ended; its files were written whole", file=sys.stderr)
    for line in write_error_lines(res.summary, written):
        print(line, file=sys.stderr)
    if res.summary.get("logs_lost"):
        where = ", ".join(f"peer {i}: {v['error']}" for i, v in res.summary["logs_lost"].items())
        print(
            f"orchestrator run: note: peer logs incomplete in {out / 'logs'} ({where}); the peers ran on",
            file=sys.stderr,
        )
    warning = health_warning(res.summary)
    if warning:
        print(warning, file=sys.stderr)
    status = int(res.summary["exit_status"])
    if status == ExitStatus.OK and warning and args.strict:
        return ExitStatus.DEGRADED
    return status
