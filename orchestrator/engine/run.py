"""One distributed run, from a resolved config to its result: launch, join, start, supervise, collect.

Steps: choose a run id and every session's endpoints (orchestrator.engine.endpoints, from
the config's ``hosts`` and ``zenoh``); open the control plane (serves the config, watches
liveliness and status; the router of the client topology); launch the N peers, each with
its host's launcher (orchestrator.engine.launch: local, netns, ssh);
wait until all report ready (a timeout names the ones that never came); start them
together; supervise until every peer is done; fetch every trace over its queryable;
assemble the Trace and build summary.json's content (orchestrator.report.summary).

A peer that dies mid-run (killed, or an error in its loop) is noticed within ~0.1 s (its
process's exit, its liveliness token, or its ``failed`` status); the others are told on
``ctl/gone``, drop it as a leaver (each from an update it reports: docs/scenarios.md) and
finish; its trace is kept up to its last flush (spool file or ``rows/<i>``); exit status
PEER_FAILED. Ctrl-C (or SIGTERM/SIGHUP) stops the peers, still collects what
they recorded (within ~1.5 s) and marks the run ``interrupted``. No peer outlives the run.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from network.wire.control import PeerExit
from network.wire.timebase import now_ns
from orchestrator.analysis.reference import Trace
from orchestrator.engine.collect import PeerResult, assemble, timing_stats
from orchestrator.engine.control import ControlPlane
from orchestrator.engine.endpoints import Endpoints, plan
from orchestrator.engine.host import cpu_ticks, steal_between
from orchestrator.engine.launch import PeerGroup, PeerPlan, ignore_interrupts, launcher_for
from orchestrator.exit_status import ExitStatus
from orchestrator.report import summary as summary_mod
from orchestrator.report.health import DEFAULT_MAX_MISS_RATE, health

DETECT_POLL_S = 0.05  # how often the orchestrator checks its peers during the run
CONFIG_TIMEOUT_S = 6.0  # a launched peer that cannot reach the orchestrator gives up after this
STALL_S = 20.0  # no step anywhere for this long: the run is stalled
REALTIME_GRACE_S = 15.0  # a realtime run not done this long after its planned end has failed


class RunError(RuntimeError):
    """The run could not complete (a peer never joined, stopped early, the run stalled)."""


@dataclass
class RunResult:
    """summary.json's content, the assembled Trace (None if the run never started), each peer's result."""

    summary: dict[str, Any]
    trace: Trace | None
    results: list[PeerResult | None] = field(default_factory=list)


def new_run_id(cfg: dict) -> str:
    name = re.sub(r"[^A-Za-z0-9_-]", "_", str(cfg.get("name", "run")))[:32]
    # pid + random suffix: two runs started in one second (even from one process) never share an id
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{name}-{os.getpid()}-{secrets.token_hex(3)}"


def exit_how(rc: int | None, status: dict | None, launcher_says: str | None = None) -> str:
    """How a peer ended, in words: its exit status (named), the signal that killed it, its error;
    ``launcher_says``: what its launcher makes of the status (ssh's 255), used instead."""
    if launcher_says:
        how = launcher_says
    elif rc is None:
        how = "liveliness lost (process not ours, or still ending)"
    elif rc < 0:
        try:
            how = f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            how = f"killed by signal {-rc}"
    else:
        try:
            how = f"exited with status {rc} ({PeerExit(rc).name.lower()})"
        except ValueError:
            how = f"exited with status {rc}"
    err = (status or {}).get("error")
    return f"{how}: {err}" if err else how


def execute(
    cfg: dict,
    *,
    run_id: str | None = None,
    log_dir: Path | None = None,
    join_timeout_s: float = 30.0,
    external: Sequence[int] = (),
    announce: Callable[[str], None] | None = None,
    peer_args: dict[int, Sequence[str]] | None = None,
    on_started: Callable[[PeerGroup, ControlPlane], None] | None = None,
    on_progress: Callable[[dict[int, dict]], None] | None = None,
    max_miss_rate: float = DEFAULT_MAX_MISS_RATE,
) -> RunResult:
    """Run one distributed experiment from a resolved config; never leaves a peer behind.

    ``external``: indices of peers started by hand (not launched here); ``announce(text)``
    is told how to start them. ``peer_args``: extra command-line arguments per launched
    peer (tests: fault injection). ``on_started(group, plane)``: called once the peers were
    told to start (tests and the fault benchmark kill a peer from there). ``on_progress``:
    called with every peer's newest status ~20 times a second during the run.
    ``max_miss_rate``: above it a realtime run's health is "degraded" (orchestrator.report.health).

    A peer that dies during the run does not end it: the others are told (``ctl/gone``),
    finish, and the summary marks it failed (``failed_peers``, per peer ``failed``,
    ``exit``, ``exit_how``, ``last_step``), ``error`` says which, ``exit_status`` is PEER_FAILED.
    """
    run = Run(
        cfg,
        run_id=run_id or new_run_id(cfg),
        log_dir=log_dir,
        join_timeout_s=join_timeout_s,
        external=external,
        announce=announce,
        peer_args=peer_args,
        on_started=on_started,
        on_progress=on_progress,
        max_miss_rate=max_miss_rate,
    )
    return run.execute()


class Run:
    """The state of one run while :meth:`execute` goes through it (see :func:`execute`)."""

    def __init__(
        self,
        cfg: dict,
        *,
        run_id: str,
        log_dir: Path | None,
        join_timeout_s: float,
        external: Sequence[int],
        announce: Callable[[str], None] | None,
        peer_args: dict[int, Sequence[str]] | None,
        on_started: Callable[[PeerGroup, ControlPlane], None] | None,
        on_progress: Callable[[dict[int, dict]], None] | None,
        max_miss_rate: float = DEFAULT_MAX_MISS_RATE,
    ):
        self.cfg = cfg
        self.run_id = run_id
        self.n = len(cfg["users"])
        self.log_dir = log_dir
        self.join_timeout_s = join_timeout_s
        self.external = list(external)
        self.announce = announce
        self.peer_args = peer_args or {}
        self.on_started = on_started
        self.on_progress = on_progress
        self.endpoints: Endpoints | None = None
        self.listen: list[str] = []  # the orchestrator's endpoints (the router's in the client topology)
        self.plane: ControlPlane | None = None
        self.group: PeerGroup | None = None
        self.interrupted = False
        self.error: str | None = None
        self.started = False
        self.failed: dict[int, dict] = {}
        self.results: list[PeerResult | None] = []
        self.wall_s = 0.0
        self.t0 = time.monotonic()
        self.spool_dir: Path | None = None  # where local peers append their rows (removed once assembled)
        self.max_miss_rate = max_miss_rate
        self.ticks: tuple[tuple[int, int] | None, tuple[int, int] | None] = (None, None)  # /proc/stat, start and end

    def spool_parent(self) -> str | None:
        """The spool folder's home: the run's output folder if it has one (its disk is the user's choice), else /tmp."""
        if self.log_dir is None:
            return None
        try:
            Path(self.log_dir).parent.mkdir(parents=True, exist_ok=True)
            return str(Path(self.log_dir).parent)
        except OSError:
            return None

    def execute(self) -> RunResult:
        try:
            self.endpoints = plan(self.cfg)
        except ValueError as exc:  # a host that cannot be resolved or routed to
            self.error = f"orchestrator: {exc}"
            return self.result()
        self.listen = self.endpoints.orchestrator
        try:
            self.plane = ControlPlane(self.run_id, self.cfg, self.listen)
        except Exception as exc:  # noqa: BLE001 — zenoh raises its own ZError
            self.error = (
                f"orchestrator: cannot open its Zenoh session listening on {self.listen}: {exc} (is the port taken?)"
            )
            return self.result()
        hosts = self.cfg.get("hosts") or [None] * self.n
        plans = [
            PeerPlan(i, launcher_for(hosts[i]), ep.listen, ep.connect) for i, ep in enumerate(self.endpoints.peers)
        ]
        per_peer = {i: ["--config-timeout", f"{CONFIG_TIMEOUT_S:g}", *self.peer_args.get(i, ())] for i in range(self.n)}
        self.spool_dir = Path(tempfile.mkdtemp(prefix=f"rows-{self.run_id}-", dir=self.spool_parent()))
        for p in plans:
            if p.launcher.shares_files and p.index not in self.external:
                self.plane.spools[p.index] = self.spool_dir / f"peer-{p.index}.rows"
                per_peer[p.index] += ["--spool", str(self.plane.spools[p.index])]
        self.group = PeerGroup(
            self.run_id,
            plans,
            self.cfg.get("zenoh") or {},
            self.log_dir,
            external=self.external,
            per_peer=per_peer,
        )
        try:
            try:
                self.launch_and_join()
                self.t0 = time.monotonic()
                self.ticks = (cpu_ticks(), None)
                self.plane.start()
                self.started = True
                if self.on_started is not None:
                    self.on_started(self.group, self.plane)
                self.supervise()
                self.wall_s = time.monotonic() - self.t0
            except KeyboardInterrupt:
                self.interrupted = True
            except RunError as exc:
                self.error = str(exc)
            finally:
                with ignore_interrupts():  # a second Ctrl-C / SIGTERM must not cut the clean-up short
                    self.collect()
        finally:
            self.group.kill()
            self.plane.close()
            if self.spool_dir is not None:  # every row is read: the trace files are the record
                shutil.rmtree(self.spool_dir, ignore_errors=True)
        return self.result()

    # ------------------------------------------------------------ phases

    def launch_and_join(self) -> None:
        """Start the launched peers, tell the user how to start the external ones, wait for all to be ready."""
        group, plane = self.group, self.plane
        assert group is not None and plane is not None
        group.start()
        if self.external and self.announce:
            for i in self.external:
                self.announce(
                    f"start peer {i} by hand: peer --run-id {self.run_id} --index {i} "
                    + " ".join(f"--connect {ep}" for ep in self.listen)
                    + " [--listen tcp/<this host>:<port>]"
                )

        def launched_exit() -> str | None:
            for i, rc in group.exited().items():
                how = exit_how(rc, plane.statuses().get(i), group.describe_exit(i, rc))
                launcher = group.peers[i].launcher
                where = "" if launcher.name == "local" else f" ({launcher.where()})"
                return f"peer {i} did not start{where}: {how}; its log: {group.log_tail(i) or 'no output'}"
            return None

        try:
            missing = plane.wait_ready(self.join_timeout_s, launched_exit)
        except RuntimeError as exc:
            raise RunError(str(exc)) from None
        if missing:
            never = [i for i in missing if i not in plane.ever_present]
            blind = [i for i in missing if i in plane.ever_present]
            parts = []
            if never:
                parts.append(f"peers {never} never joined")
            if blind:
                seen = {i: plane.statuses().get(i, {}).get("seen") for i in blind}
                parts.append(f"peers {blind} joined but did not see every other peer (saw {seen})")
            raise RunError(f"{'; '.join(parts)} within {self.join_timeout_s:g} s")

    def declare_failed(self, i: int, rc: int | None, status: dict) -> None:
        """Peer i died: record how and when, and tell the others (``ctl/gone``)."""
        assert self.plane is not None and self.group is not None
        rows = self.plane.rows(i)
        collected = len(rows["x_copy"]) - 1 if rows is not None else -1
        last = max(int(status.get("step", 0) or 0), collected)
        self.failed[i] = {
            "exit": rc,
            "exit_how": exit_how(rc, status, self.group.describe_exit(i, rc)),
            "last_step": last,
            "detected_at_ns": now_ns(),
            "phase": status.get("phase"),
        }
        self.plane.gone(i, last)

    def check_peers(self, statuses: dict[int, dict], present: set[int]) -> None:
        """Declare failed every peer that is not done and whose process exited, token went, or status says so."""
        group = self.group
        assert group is not None
        exited = group.exited()
        for i in range(self.n):
            status = statuses.get(i, {})
            if i in self.failed or status.get("phase") == "done":
                continue
            if i in exited:
                self.declare_failed(i, exited[i], status)
            elif status.get("phase") == "failed" or i not in present:
                rc = None
                popen = group.peers[i].popen
                if popen is not None:  # give its exit status a moment to show
                    try:
                        rc = popen.wait(0.3)
                    except Exception:  # noqa: BLE001 — TimeoutExpired: it lingers; it will be killed
                        rc = None
                self.declare_failed(i, rc, status)

    def supervise(self) -> None:
        """Until every surviving peer reports done (RunError if one stops early or the run stalls)."""
        plane = self.plane
        assert plane is not None
        duration = float(self.cfg["duration_s"])
        realtime = self.cfg.get("clock", "realtime") == "realtime"
        deadline = time.monotonic() + (duration + REALTIME_GRACE_S if realtime else float("inf"))
        last_total, last_change = -1, time.monotonic()
        while True:
            with plane.changed:
                plane.changed.wait(DETECT_POLL_S)
                present = set(plane.present)
            statuses = plane.statuses()
            if self.on_progress is not None:
                self.on_progress(statuses)
            self.check_peers(statuses, present)
            alive = [i for i in range(self.n) if i not in self.failed]
            phases = [statuses.get(i, {}).get("phase") for i in range(self.n)]
            if all(phases[i] in ("done", "stopped") for i in alive):
                stopped = [i for i in alive if phases[i] == "stopped"]
                if stopped:
                    raise RunError(f"peers {stopped} stopped early")
                return
            total = sum(int(statuses.get(i, {}).get("step", 0)) for i in alive)
            now = time.monotonic()
            if total != last_total:
                last_total, last_change = total, now
            elif now - last_change > STALL_S:
                steps = [statuses.get(i, {}).get("step") for i in range(self.n)]
                raise RunError(f"no progress for {STALL_S:g} s (steps {steps})")
            if now > deadline:
                raise RunError(f"not done {duration + REALTIME_GRACE_S:g} s after the start (phases {phases})")

    def collect(self) -> None:
        """Stop what still runs, fetch every trace (the rows alone of the dead), release and reap the peers."""
        plane, group = self.plane, self.group
        assert plane is not None and group is not None
        if self.started and not self.wall_s:
            self.wall_s = time.monotonic() - self.t0
        if self.started:
            self.ticks = (self.ticks[0], cpu_ticks())
        if self.interrupted or self.error:
            plane.stop()
        if self.started:
            # Interrupted: at most ~1.2 s for the traces (the peers stop within ~0.1 s and
            # serve them at once), so every peer is gone within 2 s of the signal.
            wait_s = 1.2 if self.interrupted else 5.0 if self.error else 15.0
            self.results = plane.fetch_all(timeout_s=15.0, skip=set(self.failed), deadline=time.monotonic() + wait_s)
            for i in range(self.n):
                if self.results[i] is None:  # dead, or no answer: its rows as far as they came
                    self.results[i] = plane.rows_result(
                        i, {"failed": i in self.failed, "interrupted": self.interrupted}
                    )
            for r in self.results:
                if r is not None:
                    r.stats.update(timing_stats(r.arrays, r.stats))
        plane.exit()
        # A failed peer that still runs (cut off by its network: it cannot hear ctl/exit) is not waited for.
        group.wait(0.5 if self.interrupted else 3.0, skip=set(self.failed))
        group.kill(grace_s=0.5 if self.interrupted else 2.0)

    # ------------------------------------------------------------ the result

    def result(self) -> RunResult:
        exit_codes = self.group.exit_codes() if self.group else {i: None for i in range(self.n)}
        statuses = self.plane.statuses() if self.plane else {}
        for i, f in self.failed.items():
            if f.get("exit") is None and i not in self.external:
                f["exit"] = exit_codes.get(i)
                says = self.group.describe_exit(i, f["exit"]) if self.group else None
                f["exit_how"] = exit_how(f["exit"], statuses.get(i), says)
            r = self.results[i] if self.results else None
            f["steps_collected"] = len(r.arrays["x_copy"]) - 1 if r is not None else -1
            f["last_step"] = max(f["last_step"], f["steps_collected"])
        if self.failed and not self.error and not self.interrupted:
            self.error = "; ".join(
                f"peer {i} failed at step {f['last_step']} ({f['exit_how']})" for i, f in sorted(self.failed.items())
            )
        trace, steps = assemble(self.cfg, self.results, set(self.failed)) if self.started else (None, 0)
        missing_traces = [i for i, r in enumerate(self.results) if r is None]
        if self.started and missing_traces and not self.error:
            self.error = f"no trace from peers {missing_traces}"
        status = (
            ExitStatus.INTERRUPTED
            if self.interrupted
            else ExitStatus.PEER_FAILED
            if self.failed
            else ExitStatus.RUN_FAILED
            if self.error
            else ExitStatus.OK
        )
        summary = summary_mod.build(
            self.cfg,
            trace,
            steps,
            self.results or [None] * self.n,
            exit_codes,
            self.wall_s,
            self.run_id,
            interrupted=self.interrupted,
            error=self.error,
            failed=self.failed,
            pids=self.group.pids() if self.group else None,
        )
        load = (os.getloadavg()[0], os.cpu_count() or 1) if hasattr(os, "getloadavg") else None
        summary["health"] = health(summary, steal_between(*self.ticks), self.max_miss_rate, load)
        summary["exit_status"] = int(status)
        if self.plane is not None and self.plane.rejected:
            summary["orchestrator_rejected"] = dict(self.plane.rejected)
        return RunResult(summary, trace, self.results)
