"""`orchestrator run CONFIG`: N peer processes over Zenoh, traces collected, checked against the model.

Steps: choose free ports and a run id; open the orchestrator's Zenoh session (serves the
config, watches liveliness and status); launch the N peers (orchestrator/launch.py); wait
until all report ready (a timeout names the ones that never came); start them together;
show progress until every peer is done; fetch every trace over its queryable; write
summary.json, trace.npz/.csv, timing.npz and the figures into the output folder.

A peer that dies mid-run (killed, or an error in its loop) is noticed within ~0.1 s (its
process's exit, its liveliness token, or its ``failed`` status); the others are told on
``ctl/gone`` and finish; its trace is kept up to the last chunk it streamed on ``rows/<i>``;
exit status 3. Ctrl-C (or SIGTERM/SIGHUP) stops the peers, still collects and writes what
they recorded (within ~1.5 s), marks the summary ``interrupted`` and exits with 130. No peer
outlives the orchestrator. Exit statuses: EXIT_* below and README, "Lifecycle and exit statuses".
"""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from network.transport import free_port, loopback_endpoint
from orchestrator.analysis.reference import Trace
from orchestrator.cli.common import jsonable, load_config, print_json
from orchestrator.engine.collect import PeerResult, RunLink, assemble
from orchestrator.engine.launch import PeerGroup, ignore_interrupts, install_signal_handlers
from orchestrator.report import summary as summary_mod
from orchestrator.report.plots import plot_delta, plot_positions
from orchestrator.report.traces import write_traces
from peer.model.params import n_steps as config_steps

# Exit statuses of `orchestrator run` (README, "Lifecycle and exit statuses").
EXIT_OK = 0  # every peer finished every step
EXIT_FAILED = 1  # the run could not be made: a peer never started / joined, a stall, no trace
EXIT_USAGE = 2  # bad input: config, override, option (nothing started)
EXIT_PEER_FAILED = 3  # a peer died during the run; the survivors finished, summary marks it failed
EXIT_INTERRUPTED = 130  # Ctrl-C / SIGTERM / SIGHUP: peers stopped, what was collected is written

DETECT_POLL_S = 0.05  # how often the orchestrator checks its peers during the run
CONFIG_TIMEOUT_S = 6.0  # a launched peer that cannot reach the orchestrator gives up after this


class RunError(RuntimeError):
    """The run could not complete (a peer never joined, died, stalled)."""


@dataclass
class RunResult:
    summary: dict[str, Any]
    trace: Trace | None
    results: list[PeerResult | None] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.summary.get("error") and not self.summary.get("interrupted")


def new_run_id(cfg: dict) -> str:
    name = re.sub(r"[^A-Za-z0-9_-]", "_", str(cfg.get("name", "run")))[:32]
    # pid + random suffix: two runs started in one second (even from one process) never share an id
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{name}-{os.getpid()}-{secrets.token_hex(3)}"


def _peer_connect(listen: list[str]) -> list[str]:
    """Where locally launched peers connect: the orchestrator's endpoints, 0.0.0.0 → 127.0.0.1."""
    return [re.sub(r"^(\w+)/(0\.0\.0\.0|\[::\])(:)", r"\1/127.0.0.1\3", ep) for ep in listen]


class _Progress:
    """A rich progress bar on stderr with live loop health (min step, misses, worst lateness)."""

    def __init__(self, enabled: bool, n_steps: int, clock: str):
        self.enabled = enabled
        self.bar = None
        if enabled:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total}"),
                TextColumn("{task.fields[health]}"),
                TimeElapsedColumn(),
                console=Console(stderr=True),
                transient=False,
            )
            self.task = self.bar.add_task(f"{clock} run", total=n_steps, health="")
            self.bar.start()

    def update(self, statuses: dict[int, dict], n: int) -> None:
        if not self.bar:
            return
        steps = [statuses.get(i, {}).get("step", 0) for i in range(n)]
        misses = sum(int(s.get("misses") or 0) for s in statuses.values())
        late = max((float(s.get("late_us_max") or 0.0) for s in statuses.values()), default=0.0)
        self.bar.update(
            self.task,
            completed=min(steps) if steps else 0,
            health=f"misses {misses}  late≤{late:.0f} µs  steps {steps}",
        )

    def close(self) -> None:
        if self.bar:
            self.bar.stop()


def orchestrator_listen(cfg: dict) -> list[str]:
    """The orchestrator's listen endpoints: the config's ``zenoh.listen`` if given, else one
    ``tcp/127.0.0.1:<free port>`` (nothing beyond the loopback unless asked for)."""
    return list((cfg.get("zenoh") or {}).get("listen") or [loopback_endpoint(free_port())])


def _exit_how(rc: int | None, status: dict | None) -> str:
    if rc is None:
        how = "liveliness lost (process not ours, or still ending)"
    elif rc < 0:
        try:
            how = f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            how = f"killed by signal {-rc}"
    else:
        how = f"exited with status {rc}"
    err = (status or {}).get("error")
    return f"{how}: {err}" if err else how


def _session_error(exc: Exception, listen: list[str]) -> str:
    return f"orchestrator: cannot open its Zenoh session listening on {listen}: {exc} (is the port taken?)"


def execute(
    cfg: dict,
    *,
    run_id: str | None = None,
    log_dir: Path | None = None,
    progress: bool = False,
    join_timeout_s: float = 30.0,
    external: Sequence[int] = (),
    announce=None,
    peer_args: dict[int, Sequence[str]] | None = None,
    on_started=None,
) -> RunResult:
    """Run one distributed experiment from a resolved config; never leaves a peer behind.

    ``external``: indices of peers started by hand (not launched here); ``announce(text)``
    is told how to start them. ``peer_args``: extra command-line arguments per launched
    peer (tests: fault injection). ``on_started(group, link)``: called once the peers were
    told to start (tests and the fault benchmark kill a peer from there).

    A peer that dies during the run does not end it: the others are told (``ctl/gone``),
    finish, and the summary marks it failed (``failed_peers``, per peer ``failed``,
    ``exit``, ``exit_how``, ``last_step``), ``error`` says which, ``exit_status`` is 3.
    """
    run_id = run_id or new_run_id(cfg)
    n = len(cfg["users"])
    n_steps = config_steps(cfg)
    zc = cfg.get("zenoh") or {}
    listen = orchestrator_listen(cfg)
    try:
        link = RunLink(run_id, cfg, listen)
    except Exception as exc:  # noqa: BLE001 — zenoh raises its own ZError
        err = _session_error(exc, listen)
        return RunResult(
            {
                "run_id": run_id,
                "config": cfg,
                "clock": cfg.get("clock"),
                "n_users": n,
                "steps": 0,
                "wall_s": 0.0,
                "stable": False,
                "interrupted": False,
                "error": err,
                "failed_peers": [],
                "exit_status": EXIT_FAILED,
                "peers": [{"index": i, "exit": None} for i in range(n)],
                "links": [],
            },
            None,
            [],
        )
    per_peer = {i: ["--config-timeout", f"{CONFIG_TIMEOUT_S:g}", *(peer_args or {}).get(i, ())] for i in range(n)}
    group = PeerGroup(run_id, n, _peer_connect(listen), zc, log_dir, external=external, per_peer=per_peer)
    interrupted, error, started = False, None, False
    failed: dict[int, dict] = {}
    results: list[PeerResult | None] = []
    wall_s, t0 = 0.0, time.monotonic()
    bar = _Progress(progress, n_steps, cfg.get("clock", "realtime"))
    try:
        try:
            group.start()
            if external and announce:
                for i in external:
                    announce(
                        f"start peer {i} by hand: peer --run-id {run_id} --index {i} "
                        + " ".join(f"--connect {ep}" for ep in listen)
                        + " [--listen tcp/<this host>:<port>]"
                    )

            def launched_exit() -> str | None:
                for i, rc in group.exited().items():
                    return (
                        f"peer {i} did not start: {_exit_how(rc, link.status.get(i))}; "
                        f"its log: {group.log_tail(i) or 'no output'}"
                    )
                return None

            try:
                missing = link.wait_ready(join_timeout_s, launched_exit)
            except RuntimeError as exc:
                raise RunError(str(exc)) from None
            if missing:
                never = [i for i in missing if i not in link.ever_present]
                blind = [i for i in missing if i in link.ever_present]
                parts = []
                if never:
                    parts.append(f"peers {never} never joined")
                if blind:
                    seen = {i: link.status.get(i, {}).get("seen") for i in blind}
                    parts.append(f"peers {blind} joined but did not see every other peer (saw {seen})")
                raise RunError(f"{'; '.join(parts)} within {join_timeout_s:g} s")
            t0 = time.monotonic()
            link.start()
            started = True
            if on_started is not None:
                on_started(group, link)
            _wait_done(link, group, n, cfg, bar, failed)
            wall_s = time.monotonic() - t0
        except KeyboardInterrupt:
            interrupted = True
        except RunError as exc:
            error = str(exc)
        finally:
            with ignore_interrupts():  # a second Ctrl-C / SIGTERM must not cut the clean-up short
                bar.close()
                if started and not wall_s:
                    wall_s = time.monotonic() - t0
                if interrupted or error:
                    link.stop()
                if started:
                    # Interrupted: at most ~1.2 s for the traces (the peers stop within ~0.1 s and
                    # serve them at once), so every peer is gone within 2 s of the signal.
                    deadline = time.monotonic() + (1.2 if interrupted else 5.0 if error else 15.0)
                    results = link.fetch_all(timeout_s=15.0, skip=set(failed), deadline=deadline)
                    for i in range(n):
                        if results[i] is None:  # dead, or no answer: its rows as streamed
                            results[i] = link.streamed_result(i, {"failed": i in failed, "interrupted": interrupted})
                link.exit()
                group.wait(0.5 if interrupted else 3.0)
                group.kill(grace_s=0.5 if interrupted else 2.0)
    finally:
        group.kill()
        link.close()
    exit_codes = group.exit_codes()
    for i, f in failed.items():
        if f.get("exit") is None and i not in set(external):
            f["exit"] = exit_codes.get(i)
            f["exit_how"] = _exit_how(f["exit"], link.status.get(i))
        if results and results[i] is not None:
            f["steps_collected"] = len(results[i].arrays["x_copy"]) - 1
            f["last_step"] = max(f["last_step"], f["steps_collected"])
        else:
            f["steps_collected"] = -1
    if failed and not error and not interrupted:
        error = "; ".join(
            f"peer {i} failed at step {f['last_step']} ({f['exit_how']})" for i, f in sorted(failed.items())
        )
    if started:
        trace, steps = assemble(cfg, results, set(failed))
    else:
        trace, steps = None, 0
    missing_traces = [i for i, r in enumerate(results) if r is None]
    if started and missing_traces and not error:
        error = f"no trace from peers {missing_traces}"
    exit_status = EXIT_INTERRUPTED if interrupted else EXIT_PEER_FAILED if failed else EXIT_FAILED if error else EXIT_OK
    summary = (
        summary_mod.build(
            cfg,
            trace,
            steps,
            results if results else [None] * n,
            exit_codes,
            wall_s,
            run_id,
            interrupted=interrupted,
            error=error,
            failed=failed,
        )
        if trace is not None
        else {
            "run_id": run_id,
            "config": cfg,
            "clock": cfg.get("clock"),
            "n_users": n,
            "steps": 0,
            "wall_s": wall_s,
            "stable": False,
            "interrupted": interrupted,
            "error": error,
            "failed_peers": sorted(failed),
            "peers": [{"index": i, "exit": rc} for i, rc in exit_codes.items()],
            "links": [],
        }
    )
    summary["exit_status"] = exit_status
    summary["pids"] = {str(p.index): p.pid for p in group.peers if p.pid}
    if link.rejected:
        summary["orchestrator_rejected"] = dict(link.rejected)
    return RunResult(summary, trace, results)


def _wait_done(link: RunLink, group: PeerGroup, n: int, cfg: dict, bar: _Progress, failed: dict[int, dict]) -> None:
    """Until every surviving peer reports done. A peer that dies (its process exits, its
    liveliness token goes, or it reports ``failed``) is recorded in ``failed`` within
    ~DETECT_POLL_S and announced to the others (``ctl/gone``), who finish without it.
    RunError if a survivor stops early or the run stalls."""
    from peer.process.clock import now_ns

    duration = float(cfg["duration_s"])
    clock = cfg.get("clock", "realtime")
    stall_s = 20.0
    deadline = time.monotonic() + (duration + 15.0 if clock == "realtime" else float("inf"))
    last_total, last_change = -1, time.monotonic()
    external = {p.index for p in group.peers if p.external}

    def fail(i: int, rc: int | None, statuses: dict) -> None:
        st = statuses.get(i, {})
        streamed = link.streamed(i)
        collected = len(streamed["x_copy"]) - 1 if streamed is not None else -1
        last = max(int(st.get("step", 0) or 0), collected)
        failed[i] = {
            "exit": rc,
            "exit_how": _exit_how(rc, st),
            "last_step": last,
            "detected_at_ns": now_ns(),
            "phase": st.get("phase"),
        }
        link.gone(i, last)

    while True:
        with link.changed:
            link.changed.wait(DETECT_POLL_S)
            statuses = dict(link.status)
            present = set(link.present)
        bar.update(statuses, n)
        phases = [statuses.get(i, {}).get("phase") for i in range(n)]
        exited = group.exited()
        for i in range(n):
            if i in failed or phases[i] == "done":
                continue
            if i in exited:
                fail(i, exited[i], statuses)
            elif phases[i] == "failed" or i not in present:
                rc = None
                if i not in external:  # give its exit status a moment to show
                    p = group.peers[i].popen
                    try:
                        rc = p.wait(0.3) if p is not None else None
                    except Exception:  # noqa: BLE001 — TimeoutExpired: it lingers; it will be killed
                        rc = None
                fail(i, rc, statuses)
        alive = [i for i in range(n) if i not in failed]
        if all(phases[i] in ("done", "stopped") for i in alive):
            stopped = [i for i in alive if phases[i] == "stopped"]
            if stopped:
                raise RunError(f"peers {stopped} stopped early")
            return
        total = sum(int(statuses.get(i, {}).get("step", 0)) for i in alive)
        now = time.monotonic()
        if total != last_total:
            last_total, last_change = total, now
        elif now - last_change > stall_s:
            raise RunError(
                f"no progress for {stall_s:g} s (steps {[statuses.get(i, {}).get('step') for i in range(n)]})"
            )
        if now > deadline:
            raise RunError(f"not done {duration + 15:g} s after the start (phases {phases})")


# ---------------------------------------------------------------- outputs


def write_outputs(out: Path, res: RunResult, plots: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    p = out / "summary.json"
    p.write_text(json.dumps(res.summary, indent=2, default=jsonable) + "\n")
    written.append(p)
    if res.trace is None:
        return written
    written += write_traces(out, res.trace)
    timing = {}
    for r in res.results:
        if r is not None:
            for name in ("lateness_ns", "work_ns", "t_ns"):
                if name in r.arrays:
                    timing[f"{name}_{r.index}"] = r.arrays[name]
    if timing:
        np.savez_compressed(out / "timing.npz", **timing)
        written.append(out / "timing.npz")
    if plots and res.trace.n_steps > 0:
        name = res.summary["config"].get("name", "run")
        title = f"{name} ({res.summary['clock']}, {res.summary['n_users']} peer processes)"
        written += [
            plot_positions(res.trace, out / "positions.png", title),
            plot_delta(res.trace, out / "delta.png", title),
        ]
    return written


def print_table(s: dict, out: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    t = Table(
        title=f"{s['config'].get('name')} — {s['clock']}, {s['n_users']} peers, {s['steps']} steps "
        f"in {s['wall_s']:.2f} s"
    )
    for col in ("user", "copy x_O [m]", "reference [m]", "misses", "late p50 [µs]", "p99 [µs]", "max [µs]", "exit"):
        t.add_column(col, justify="right")
    ref = s.get("reference_positions_final_m") or [None] * s["n_users"]
    pos = s.get("positions_final_m") or [None] * s["n_users"]
    for p in s["peers"]:
        i = p["index"]
        f = lambda v, fmt: "-" if v is None else format(v, fmt)  # noqa: E731
        t.add_row(
            str(i),
            f(pos[i], ".5f"),
            f(ref[i], ".5f"),
            f(p.get("deadline_misses"), "d"),
            f(p.get("lateness_us_p50"), ".0f"),
            f(p.get("lateness_us_p99"), ".0f"),
            f(p.get("lateness_us_max"), ".0f"),
            str(p.get("exit")),
        )
    console.print(t)
    d = s.get("delta_final_m")
    console.print(
        f"stable: {s.get('stable')}   Δ final: {d if d is None else format(d, '.4e')} m   "
        f"reference error: {s.get('reference_max_error_m')}   replay error: {s.get('replay_max_error_m')}"
    )
    if s.get("interrupted"):
        console.print("[yellow]interrupted: partial run[/yellow]")
    if s.get("error"):
        console.print(f"[red]error: {s['error']}[/red]")
    if out is not None:
        console.print(f"written to {out}/")


def command(args) -> int:
    cfg = load_config(args, clock=getattr(args, "clock", None))
    install_signal_handlers()
    run_id = new_run_id(cfg)
    out = Path(args.out) if args.out else Path("runs") / run_id
    if out.exists() and not out.is_dir():
        from orchestrator.config import ConfigError

        raise ConfigError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    external = [int(x) for x in str(getattr(args, "remote", "") or "").split(",") if x.strip()]
    res = execute(
        cfg,
        run_id=run_id,
        log_dir=out / "logs",
        progress=not args.json and sys.stderr.isatty(),
        join_timeout_s=300.0 if external else 30.0,
        external=external,
        announce=lambda text: print(text, file=sys.stderr),
    )
    with ignore_interrupts():
        write_outputs(out, res, plots=not getattr(args, "no_plots", False) and not res.summary.get("interrupted"))
    if args.json:
        print_json(res.summary)
    else:
        print_table(res.summary, out)
    return int(res.summary.get("exit_status", EXIT_OK if not res.summary.get("error") else EXIT_FAILED))
