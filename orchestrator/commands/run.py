"""`orchestrator run CONFIG`: N peer processes over Zenoh, traces collected, checked against the model.

Steps: choose free ports and a run id; open the orchestrator's Zenoh session (serves the
config, watches liveliness and status); launch the N peers (orchestrator/launch.py); wait
until all report ready (a timeout names the ones that never came); start them together;
show progress until every peer is done; fetch every trace over its queryable; write
summary.json, trace.npz/.csv, timing.npz and the figures into the output folder.

Ctrl-C (or SIGTERM/SIGHUP) stops the peers, still collects and writes what they recorded,
marks the summary ``interrupted`` and exits with 130. No peer outlives the orchestrator.
"""
from __future__ import annotations

import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from network.transport import free_port, loopback_endpoint
from orchestrator import summary as summary_mod
from orchestrator.collect import PeerResult, RunLink, assemble
from orchestrator.launch import PeerGroup, install_signal_handlers
from orchestrator.reference import Trace

from .common import load_config, print_json

EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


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
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{name}-{os.getpid()}"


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
            self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                TextColumn("{task.completed}/{task.total}"), TextColumn("{task.fields[health]}"),
                                TimeElapsedColumn(), console=Console(stderr=True), transient=False)
            self.task = self.bar.add_task(f"{clock} run", total=n_steps, health="")
            self.bar.start()

    def update(self, statuses: dict[int, dict], n: int) -> None:
        if not self.bar:
            return
        steps = [statuses.get(i, {}).get("step", 0) for i in range(n)]
        misses = sum(int(s.get("misses") or 0) for s in statuses.values())
        late = max((float(s.get("late_us_max") or 0.0) for s in statuses.values()), default=0.0)
        self.bar.update(self.task, completed=min(steps) if steps else 0,
                        health=f"misses {misses}  late≤{late:.0f} µs  steps {steps}")

    def close(self) -> None:
        if self.bar:
            self.bar.stop()


def execute(cfg: dict, *, run_id: str | None = None, log_dir: Path | None = None, progress: bool = False,
            join_timeout_s: float = 30.0, external: Sequence[int] = (), announce=None) -> RunResult:
    """Run one distributed experiment from a resolved config; never leaves a peer behind.

    ``external``: indices of peers started by hand (not launched here); ``announce(text)``
    is told how to start them.
    """
    run_id = run_id or new_run_id(cfg)
    n = len(cfg["users"])
    n_steps = int(round(float(cfg["duration_s"]) * float(cfg["rate_hz"])))
    zc = cfg.get("zenoh") or {}
    listen = list(zc.get("listen") or [loopback_endpoint(free_port())])
    link = RunLink(run_id, cfg, listen)
    group = PeerGroup(run_id, n, _peer_connect(listen), zc, log_dir, external=external)
    interrupted, error, started = False, None, False
    results: list[PeerResult | None] = []
    wall_s = 0.0
    bar = _Progress(progress, n_steps, cfg.get("clock", "realtime"))
    try:
        try:
            group.start()
            if external and announce:
                for i in external:
                    announce(f"start peer {i} by hand: peer --run-id {run_id} --index {i} "
                             + " ".join(f"--connect {ep}" for ep in listen) + " [--listen tcp/<this host>:<port>]")

            def launched_exit() -> str | None:
                for i, rc in group.exited().items():
                    return f"peer {i} exited with status {rc} before the start: {group.log_tail(i) or 'no output'}"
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
            _wait_done(link, group, n, cfg, bar)
            wall_s = time.monotonic() - t0
        except KeyboardInterrupt:
            interrupted = True
        except RunError as exc:
            error = str(exc)
        finally:
            bar.close()
            if started and not wall_s:
                wall_s = time.monotonic() - t0
            if interrupted or error:
                link.stop()
            if started:
                results = link.fetch_all(timeout_s=5.0 if (interrupted or error) else 15.0)
            link.exit()
            group.wait(3.0)
    finally:
        group.kill()
        link.close()
    if started:
        trace, steps = assemble(cfg, results)
    else:
        trace, steps = None, 0
    missing_traces = [i for i, r in enumerate(results) if r is None]
    if started and missing_traces and not error:
        error = f"no trace from peers {missing_traces}"
    summary = summary_mod.build(cfg, trace, steps, results if results else [None] * n, group.exit_codes(),
                                wall_s, run_id, interrupted=interrupted, error=error) if trace is not None else \
        {"run_id": run_id, "config": cfg, "clock": cfg.get("clock"), "n_users": n, "steps": 0, "wall_s": wall_s,
         "stable": False, "interrupted": interrupted, "error": error,
         "peers": [{"index": i, "exit": rc} for i, rc in group.exit_codes().items()], "links": []}
    return RunResult(summary, trace, results)


def _wait_done(link: RunLink, group: PeerGroup, n: int, cfg: dict, bar: _Progress) -> None:
    """Until every peer reports done; RunError if one dies or the run stalls."""
    duration = float(cfg["duration_s"])
    clock = cfg.get("clock", "realtime")
    stall_s = 20.0
    deadline = time.monotonic() + (duration + 15.0 if clock == "realtime" else float("inf"))
    last_total, last_change = -1, time.monotonic()
    while True:
        with link.changed:
            link.changed.wait(0.1)
            statuses = dict(link.status)
        bar.update(statuses, n)
        phases = [statuses.get(i, {}).get("phase") for i in range(n)]
        if all(p in ("done", "stopped") for p in phases):
            if any(p == "stopped" for p in phases):
                raise RunError(f"peers {[i for i, p in enumerate(phases) if p == 'stopped']} stopped early")
            return
        for i, rc in group.exited().items():
            raise RunError(f"peer {i} exited with status {rc} during the run: {group.log_tail(i) or 'no output'}")
        gone = [i for i in range(n) if i not in link.present and phases[i] not in ("done",)]
        if gone:
            raise RunError(f"peers {gone} went away during the run (liveliness lost)")
        total = sum(int(statuses.get(i, {}).get("step", 0)) for i in range(n))
        now = time.monotonic()
        if total != last_total:
            last_total, last_change = total, now
        elif now - last_change > stall_s:
            raise RunError(f"no progress for {stall_s:g} s (steps {[statuses.get(i, {}).get('step') for i in range(n)]})")
        if now > deadline:
            raise RunError(f"not done {duration + 15:g} s after the start (phases {phases})")


# ---------------------------------------------------------------- outputs

def write_outputs(out: Path, res: RunResult, plots: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    p = out / "summary.json"
    p.write_text(json.dumps(res.summary, indent=2, default=_jsonable) + "\n")
    written.append(p)
    if res.trace is None:
        return written
    written += _write_traces(out, res.trace)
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
        written += _plot(out, res.trace, title)
    return written


def _write_traces(out: Path, trace: Trace) -> list[Path]:
    try:
        from orchestrator.traces import write_traces
        return list(write_traces(out, trace))
    except ImportError:
        pass
    arrays = trace.arrays()
    np.savez_compressed(out / "trace.npz", **arrays)
    n = trace.n_users
    names = ("x_device", "v_device", "x_copy", "v_copy", "f_coupling", "f_coordination")
    cols = ["t_s"] + [f"{name}_{i}" for name in names for i in range(n)]
    data = np.column_stack([trace.t_s] + [arrays[name][:, i] for name in names for i in range(n)])
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    used = np.column_stack([trace.used_step[:, i, j] for i, j in pairs])
    with open(out / "trace.csv", "w") as f:
        f.write(",".join(cols + [f"used_{i}_{j}" for i, j in pairs]) + "\n")
        for row, urow in zip(data, used):
            f.write(",".join(repr(float(v)) for v in row) + "," + ",".join(str(int(u)) for u in urow) + "\n")
    return [out / "trace.npz", out / "trace.csv"]


def _plot(out: Path, trace: Trace, title: str) -> list[Path]:
    try:
        from orchestrator.plots import plot_delta, plot_positions
    except ImportError:
        plot_positions = plot_delta = None
    paths = [out / "positions.png", out / "delta.png"]
    if plot_positions is not None:
        plot_positions(trace, paths[0], title)
        plot_delta(trace, paths[1], title)
        return paths
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from orchestrator.metrics import delta
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i in range(trace.n_users):
        line, = ax.plot(trace.t_s, trace.x_device[:, i], lw=1.2, label=f"device {i + 1}")
        ax.plot(trace.t_s, trace.x_copy[:, i], lw=1.2, ls="--", color=line.get_color(), label=f"copy {i + 1}")
    ax.set(xlabel="time [s]", ylabel="position [m]", title=title)
    ax.grid(alpha=0.3)
    ax.legend(ncol=2, fontsize=8)
    fig.tight_layout()
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(trace.t_s, delta(trace.x_copy) * 1e3)
    ax.set(xlabel="time [s]", ylabel="Δ [mm]", title=f"position coherence Δ(t), eq. 16 — {title}")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(paths[1], dpi=120)
    plt.close(fig)
    return paths


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(type(obj).__name__)


def print_table(s: dict, out: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table
    console = Console()
    t = Table(title=f"{s['config'].get('name')} — {s['clock']}, {s['n_users']} peers, {s['steps']} steps "
                    f"in {s['wall_s']:.2f} s")
    for col in ("user", "copy x_O [m]", "reference [m]", "misses", "late p50 [µs]", "p99 [µs]", "max [µs]", "exit"):
        t.add_column(col, justify="right")
    ref = s.get("reference_positions_final_m") or [None] * s["n_users"]
    pos = s.get("positions_final_m") or [None] * s["n_users"]
    for p in s["peers"]:
        i = p["index"]
        f = lambda v, fmt: "-" if v is None else format(v, fmt)   # noqa: E731
        t.add_row(str(i), f(pos[i], ".5f"), f(ref[i], ".5f"), f(p.get("deadline_misses"), "d"),
                  f(p.get("lateness_us_p50"), ".0f"), f(p.get("lateness_us_p99"), ".0f"),
                  f(p.get("lateness_us_max"), ".0f"), str(p.get("exit")))
    console.print(t)
    d = s.get("delta_final_m")
    console.print(f"stable: {s.get('stable')}   Δ final: {d if d is None else format(d, '.4e')} m   "
                  f"reference error: {s.get('reference_max_error_m')}   replay error: {s.get('replay_max_error_m')}")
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
        from ..config import ConfigError
        raise ConfigError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    external = [int(x) for x in str(getattr(args, "remote", "") or "").split(",") if x.strip()]
    res = execute(cfg, run_id=run_id, log_dir=out / "logs", progress=not args.json and sys.stderr.isatty(),
                  join_timeout_s=300.0 if external else 30.0,
                  external=external, announce=lambda text: print(text, file=sys.stderr))
    write_outputs(out, res, plots=not getattr(args, "no_plots", False))
    if args.json:
        print_json(res.summary)
    else:
        print_table(res.summary, out)
    if res.summary.get("interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if not res.summary.get("error") else EXIT_FAILED
