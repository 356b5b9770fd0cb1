"""One distributed run, from a resolved config to its result: launch, join, start, supervise, collect.

Steps: choose a run id and every session's endpoints (orchestrator.engine.endpoints, from
the config's ``hosts`` and ``zenoh``); open the control plane (serves the config, watches
liveliness and status; the router of the client topology); launch the N peers, each with
its host's launcher (orchestrator.engine.launch: local, netns, ssh);
wait until all report ready (a timeout names the ones that never came); start them
together; supervise until every peer is done; fetch every trace over its queryable;
assemble the Trace and build summary.json's content (orchestrator.report.summary).

The run is closed: the orchestrator writes per-run credentials (network.auth) into the
run's folder (mode 0600; a private temporary folder if that cannot be written), every
session of the run authenticates with them (the peers get the file's path in
$HAPTIC_CREDENTIALS, never the secret on a command line), and the file is removed at the end.

A peer that dies mid-run (killed, or an error in its loop) is noticed within ~0.1 s (its
process's exit, or its ``failed`` status; its liveliness token alone after TOKEN_GRACE_S);
a peer that stops talking (SIGSTOP, hung, its host gone) for STALL_S is declared stalled,
with the cause (its process state when it is ours), and killed. The others are told on
``ctl/gone``, drop it as a leaver (each from an update it reports: docs/scenarios.md) and
finish; its trace is kept up to its last flush (spool file or ``rows/<i>``); exit status
PEER_FAILED. The orchestrator's own pauses (it was stopped: its loop did not run for
PAUSE_GAP_S) are measured and never blamed on the peers. Ctrl-C (or SIGTERM/SIGHUP) stops
the peers, still collects what they recorded (within ~1.5 s) and marks the run
``interrupted``. No peer outlives the run. The verdict (orchestrator.report.verdict)
decides between OK and INVALID_RESULT.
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

from haptic_coop.network.auth import LOOPBACK_SECURITY
from haptic_coop.network.identity import node_name
from haptic_coop.network.wire.codec import MAX_VECTOR
from haptic_coop.network.wire.control import PeerExit
from haptic_coop.network.wire.timebase import now_ns
from haptic_coop.orchestrator.analysis.reference import Trace
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.hosts import is_unspecified
from haptic_coop.orchestrator.engine.collect import PeerResult, assemble, timing_stats
from haptic_coop.orchestrator.engine.control import ControlPlane
from haptic_coop.orchestrator.engine.endpoints import Endpoints, link_protocol, plan, split_endpoint
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between
from haptic_coop.orchestrator.engine.janitor import Janitor
from haptic_coop.orchestrator.engine.launch import (
    PeerGroup,
    PeerPlan,
    ignore_interrupts,
    launcher_for,
    take_held_interrupt,
)
from haptic_coop.orchestrator.engine.secrets import RunSecrets
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.orchestrator.report import summary as summary_mod
from haptic_coop.orchestrator.report import verdict
from haptic_coop.orchestrator.report.health import DEFAULT_MAX_MISS_RATE, health
from haptic_coop.orchestrator.report.outcome import peer_outcome
from haptic_coop.peer.model.membership import membership
from haptic_coop.peer.model.params import server_indices

# A run's peer processes: the wire's version 3 holds a pair for each of 256 receivers.
MAX_PEERS = MAX_VECTOR // 2
DETECT_POLL_S = 0.05  # how often the orchestrator checks its peers during the run
# A launched peer that cannot reach the orchestrator's session gives up after this [s]: a
# base plus a share per peer (64 Python processes starting on 2 cores take their time).
CONNECT_TIMEOUT_S = 5.0
CONNECT_PER_PEER_S = 0.25
JOIN_PER_PEER_S = 0.5  # the join timeout grows by this per peer [s]
STALL_S = 20.0  # no status from a peer, or no step anywhere, for this long: stalled [s]
TOKEN_GRACE_S = 5.0  # a peer's token away this long (its process, if ours, alive): gone [s]
PAUSE_GAP_S = 1.0  # the supervision loop (every 50 ms) did not run this long: the orchestrator was paused
REALTIME_GRACE_S = 15.0  # a realtime run not done this long after its planned end has failed ...
STALL_MARGIN_S = 5.0  # ... and never before a peer silent from near the end is declared stalled, plus this
FETCH_WAIT_S = 15.0  # at the end, how long the traces of peers still finishing are waited for [s]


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
    on_launched: Callable[[PeerGroup, ControlPlane], None] | None = None,
    on_started: Callable[[PeerGroup, ControlPlane], None] | None = None,
    on_progress: Callable[[dict[int, dict]], None] | None = None,
    run_dir: Path | None = None,
    max_miss_rate: float = DEFAULT_MAX_MISS_RATE,
) -> RunResult:
    """Run one distributed experiment from a resolved config; never leaves a peer behind.

    ``external``: indices of peers started by hand (not launched here); ``announce(text)``
    is told how to start them. ``peer_args``: extra command-line arguments per launched
    peer (tests: fault injection). ``on_launched(group, plane)``: called once the peers
    were launched, before the join (tests start hand-made peers from there);
    ``on_started(group, plane)``: once they were told to start (tests and the fault
    benchmark kill a peer from there). ``on_progress``: called with every peer's newest
    status ~20 times a second during the run. ``run_dir``: where the run's credentials
    file goes (a private temporary folder if None or not writable).
    ``join_timeout_s`` grows by JOIN_PER_PEER_S per peer.
    ``max_miss_rate``: above it a realtime run's health is "degraded" (orchestrator.report.health).

    A peer that dies during the run does not end it: the others are told (``ctl/gone``),
    finish, and the summary marks it failed (``failed_peers``, per peer ``failed``,
    ``exit``, ``exit_how``, ``last_step``), ``error`` says which, ``exit_status`` is PEER_FAILED.

    At most :data:`MAX_PEERS` peer processes (ConfigError beyond, before anything starts): the
    analysis commands take far more users, a run launches one process each.
    """
    if len(cfg["users"]) > MAX_PEERS:
        raise ConfigError(f"users.count: at most {MAX_PEERS} peer processes in a run, got {len(cfg['users'])}")
    run = Run(
        cfg,
        run_id=run_id or new_run_id(cfg),
        log_dir=log_dir,
        join_timeout_s=join_timeout_s,
        external=external,
        announce=announce,
        peer_args=peer_args,
        on_launched=on_launched,
        on_started=on_started,
        on_progress=on_progress,
        run_dir=run_dir,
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
        on_launched: Callable[[PeerGroup, ControlPlane], None] | None = None,
        on_started: Callable[[PeerGroup, ControlPlane], None] | None,
        on_progress: Callable[[dict[int, dict]], None] | None,
        run_dir: Path | None = None,
        max_miss_rate: float = DEFAULT_MAX_MISS_RATE,
    ):
        self.cfg = cfg
        self.run_id = run_id
        self.n = len(cfg["users"])
        self.servers = server_indices(cfg)  # a scheme's server nodes: one failing ends the run
        self.log_dir = log_dir
        self.run_dir = run_dir
        self.join_timeout_s = join_timeout_s + JOIN_PER_PEER_S * self.n
        self.connect_timeout_s = CONNECT_TIMEOUT_S + CONNECT_PER_PEER_S * self.n
        self.external = list(external)
        self.announce = announce
        self.peer_args = peer_args or {}
        self.on_launched = on_launched
        self.on_started = on_started
        self.on_progress = on_progress
        self.credentials: RunSecrets | None = None
        self.endpoints: Endpoints | None = None
        self.listen: list[str] = []  # the orchestrator's endpoints (the router's in the client topology)
        self.plane: ControlPlane | None = None
        self.group: PeerGroup | None = None
        self.interrupted = False
        self.diverged: list[int] = []  # the peers that said their state diverged (the run was stopped for it)
        self.diverged_stop_sent = False
        self.error: str | None = None
        self.started = False
        self.failed: dict[int, dict] = {}
        self.results: list[PeerResult | None] = []
        self.logs_lost: dict[int, dict] = {}
        self.pauses_s: list[float] = []  # the orchestrator's own pauses seen during the run [s]
        self.resumed_at = 0.0  # monotonic time the last pause ended (silences are counted from then)
        self.absent_since: dict[int, float] = {}  # peers whose token is away, since when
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
        take_held_interrupt()  # one held by an earlier run of this process was that run's
        try:
            self.credentials = self.write_secrets()
        except OSError as exc:
            self.error = f"orchestrator: cannot write the run's credentials file: {exc.strerror or exc}"
            return self.result()
        try:
            return self.execute_with(self.credentials)
        finally:
            self.credentials.remove()

    def write_secrets(self) -> RunSecrets:
        """The run's secret files, by its ``security.mode`` (orchestrator.engine.secrets)."""
        hosts = self.cfg.get("hosts") or [{}] * self.n
        given = [split_endpoint(ep)[1] for ep in (self.cfg.get("zenoh") or {}).get("listen") or []]
        return RunSecrets(
            mode=(self.cfg.get("security") or {}).get("mode") or LOOPBACK_SECURITY,
            run_id=self.run_id,
            run_dir=self.run_dir,
            nodes=[node_name(i, server=i in self.servers) for i in range(self.n)],
            addresses=[[h["address"]] if h.get("address") else [] for h in hosts],
            orchestrator_addresses=[a for a in given if not is_unspecified(a)],
        )

    def execute_with(self, credentials: RunSecrets) -> RunResult:
        """Long because it is the run's outline: each phase in order, and the clean-up of each."""
        try:
            self.endpoints = plan(self.cfg)
        except ValueError as exc:  # a host that cannot be resolved or routed to
            self.error = f"orchestrator: {exc}"
            return self.result()
        self.listen = self.endpoints.orchestrator
        hosts = self.cfg.get("hosts") or [None] * self.n
        plans = [
            PeerPlan(i, launcher_for(hosts[i]), ep.listen, ep.connect, credentials=credentials.handover(i))
            for i, ep in enumerate(self.endpoints.peers)
        ]
        try:
            self.plane = ControlPlane(
                self.run_id,
                self.cfg,
                self.listen,
                credentials_file=None if credentials.orchestrator_file is None else str(credentials.orchestrator_file),
                # a process of this machine started here: only that very process may join as its index
                launched=[p.index for p in plans if p.launcher.parent_is_us and p.index not in self.external],
            )
        except Exception as exc:  # noqa: BLE001 — zenoh raises its own ZError
            self.error = (
                f"orchestrator: cannot open its Zenoh session listening on {self.listen}: {exc} (is the port taken?)"
            )
            return self.result()
        if self.announce is not None:  # what a lab's own observer needs (docs/wire.md)
            held = credentials.observer_file
            self.announce(
                f"run {self.run_id}: orchestrator on {', '.join(self.listen)}; "
                + ("no credentials (security.mode none)" if held is None else f"credentials {held}")
            )
        timeouts = ["--connect-timeout", f"{self.connect_timeout_s:g}", "--join-timeout"]
        timeouts.append(f"{self.join_timeout_s + 10.0:g}")  # the orchestrator gives up first
        per_peer = {i: [*timeouts, *self.peer_args.get(i, ())] for i in range(self.n)}
        self.spool_dir = Path(tempfile.mkdtemp(prefix=f"rows-{self.run_id}-", dir=self.spool_parent()))
        # the secret and the spool go even if this process is killed (orchestrator.engine.janitor)
        janitor = Janitor([*credentials.janitor_paths(), self.spool_dir])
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
            shared_scheduling=self.cfg.get("clock") == "lockstep",
        )
        try:
            self.run_phases()
        finally:
            # a signal from here on must not cut short the clean-up or the result (the campaign's
            # seed 67: a SIGINT while the summary was made lost the whole run): held, then owed
            with ignore_interrupts():
                self.group.kill()
                self.logs_lost = self.group.close_logs()
                self.plane.close()
                if self.spool_dir is not None:  # every row is read: the trace files are the record
                    shutil.rmtree(self.spool_dir, ignore_errors=True)
                credentials.remove()
                janitor.release()
        with ignore_interrupts():
            result = self.result()
            if take_held_interrupt():  # the run ends as interrupted, with everything it collected
                self.interrupted = True
                result = self.result()
        return result

    def run_phases(self) -> None:
        """Launch, join, start, supervise; collect whatever happened."""
        group, plane = self.group, self.plane
        assert group is not None and plane is not None
        try:
            self.launch_and_join()
            self.t0 = time.monotonic()
            self.ticks = (cpu_ticks(), None)
            plane.start()
            self.started = True
            if self.on_started is not None:
                self.on_started(group, plane)
            self.supervise()
            self.wall_s = time.monotonic() - self.t0
        except KeyboardInterrupt:
            self.interrupted = True
        except RunError as exc:
            self.error = str(exc)
        finally:
            with ignore_interrupts():  # a second Ctrl-C / SIGTERM must not cut the clean-up short
                self.collect()
            if take_held_interrupt():  # one that came during the collect still ends the run as interrupted
                self.interrupted = True

    # ------------------------------------------------------------ phases

    def launch_and_join(self) -> None:
        """Start the launched peers, tell the user how to start the external ones, wait for all to be ready."""
        group, plane = self.group, self.plane
        assert group is not None and plane is not None
        group.start()
        for i, pid in group.local_pids().items():
            plane.expect(i, pid)
        self.announce_external()
        if self.on_launched is not None:
            self.on_launched(group, plane)

        def launched_exit() -> str | None:
            for i, rc in group.exited().items():
                how = exit_how(rc, plane.statuses().get(i), group.describe_exit(i, rc))
                launcher = group.peers[i].launcher
                where = "" if launcher.name == "local" else f" ({launcher.where()})"
                return f"peer {i} did not start{where}: {how}; it said: {group.error_line(i) or 'nothing'}"
            return None

        try:
            missing = plane.wait_ready(self.join_timeout_s, launched_exit)
        except RuntimeError as exc:
            raise RunError(str(exc) + self.refusals()) from None
        if missing:
            ever = plane.seen_ever()
            never = [i for i in missing if i not in ever]
            blind = [i for i in missing if i in ever]
            parts = []
            if never:
                parts.append(f"peers {never} never joined")
            if blind:
                seen = {i: plane.statuses().get(i, {}).get("seen") for i in blind}
                parts.append(f"peers {blind} joined but did not see every other peer (saw {seen})")
            raise RunError(f"{'; '.join(parts)} within {self.join_timeout_s:g} s" + self.refusals())

    def announce_external(self) -> None:
        assert self.credentials is not None
        if not (self.external and self.announce):
            return
        proto = link_protocol(self.cfg)
        for i in self.external:
            self.announce(
                f"start peer {i} by hand: peer --run-id {self.run_id} --index {i} "
                + " ".join(f"--connect {ep}" for ep in self.listen)
                + self.handed(i, f" [--listen {proto}/<this host>:<port>]")
            )

    def handed(self, i: int, listen: str) -> str:
        """The rest of peer i's by-hand command line: its secret (none in security.mode none), ``listen``."""
        assert self.credentials is not None
        held = self.credentials.node_files[i]
        if held is None:
            return listen
        return f" --credentials {held}{listen} (on another host: copy that file there, mode 0600)"

    def refusals(self) -> str:
        assert self.plane is not None
        refused = self.plane.admissions()[1]
        return "".join(f"; refused a claimant of index {r['index']} (pid {r['pid']}): {r['reason']}" for r in refused)

    def declare_failed(self, i: int, rc: int | None, status: dict, cause: str | None = None) -> None:
        """Peer i died (or stalled: ``cause``): record how and when, and tell the others (``ctl/gone``)."""
        assert self.plane is not None and self.group is not None
        rows = self.plane.rows(i)
        collected = len(rows["x_copy"]) - 1 if rows is not None else -1
        last = max(int(status.get("step", 0) or 0), collected)
        self.failed[i] = {
            "exit": rc,
            "exit_how": f"stalled: {cause}" if cause else exit_how(rc, status, self.group.describe_exit(i, rc)),
            "last_step": last,
            "detected_at_ns": now_ns(),
            "phase": status.get("phase"),
            "stalled": cause is not None,
        }
        self.plane.gone(i, last)

    def stall_cause(self, i: int, silent_s: float) -> str:
        """Why peer i says nothing, in words: its process state if it is ours (local or netns)."""
        assert self.group is not None
        p = self.group.peers[i]
        if p.pid is None or not p.launcher.parent_is_us:
            how = f"not a process of this machine ({p.launcher.where()}): it may be stopped, hung or unreachable"
        else:
            state = process_state(p.pid)
            how = (
                "its process is stopped (SIGSTOP or SIGTSTP)"
                if state == "stopped"
                else f"its process is {state}, hung or starved"
            )
        return f"no status for {silent_s:.0f} s, {how}; killed by the orchestrator"

    def check_peers(self, statuses: dict[int, dict], present: set[int], now: float) -> None:
        """Declare failed every peer that is not done and whose process exited, whose status says
        so, whose token stayed away TOKEN_GRACE_S, or that said nothing for STALL_S (stalled)."""
        group, plane = self.group, self.plane
        assert group is not None and plane is not None
        exited = group.exited()
        heard = plane.status_times()
        for i in range(self.n):
            status = statuses.get(i, {})
            if i in self.failed or status.get("phase") == "done":
                continue
            if i in exited:
                self.declare_failed(i, exited[i], status)
                continue
            if status.get("phase") == "failed":
                self.declare_failed(i, self.wait_exit(i), status)
                continue
            silent = now - max(heard.get(i, self.t0), self.t0, self.resumed_at)
            if silent > STALL_S:
                self.declare_failed(i, None, status, self.stall_cause(i, silent))
                group.kill_one(i)
                continue
            if i in present:
                self.absent_since.pop(i, None)
            elif now - max(self.absent_since.setdefault(i, now), self.resumed_at) > TOKEN_GRACE_S:
                self.declare_failed(i, self.wait_exit(i), status)

    def wait_exit(self, i: int) -> int | None:
        """Peer i's exit status if its launcher process ends within 0.3 s, else None."""
        assert self.group is not None
        popen = self.group.peers[i].popen
        if popen is None:
            return None
        try:
            return popen.wait(0.3)
        except Exception:  # noqa: BLE001 — TimeoutExpired: it lingers; it will be killed
            return None

    def supervise(self) -> None:
        """Until every surviving peer reports done (RunError if one stops early or the run stalls).

        Long because it is one loop: own pauses, failures, completion, stalls, the deadline."""
        plane = self.plane
        assert plane is not None
        duration = float(self.cfg["duration_s"])
        realtime = self.cfg.get("clock", "realtime") == "realtime"
        # a peer stopped near the end is declared stalled STALL_S later: the deadline must not come first
        # (it did, with 15 s against 20: exit 1, "not done", instead of the stalled peer's exit 3)
        grace = max(REALTIME_GRACE_S, STALL_S + STALL_MARGIN_S)
        deadline = time.monotonic() + (duration + grace if realtime else float("inf"))
        last_total, last_change = -1, time.monotonic()
        last_loop = time.monotonic()
        while True:
            with plane.changed:
                plane.changed.wait(DETECT_POLL_S)
                present = set(plane.present)
            now = time.monotonic()
            if now - last_loop > PAUSE_GAP_S:  # this process did not run: nobody else's fault
                gap = now - last_loop
                self.pauses_s.append(round(gap, 3))
                self.resumed_at, last_change, deadline = now, last_change + gap, deadline + gap
            last_loop = now
            statuses = plane.statuses()
            if self.on_progress is not None:
                self.on_progress(statuses)
            self.check_peers(statuses, present, now)
            for i in self.servers:
                if i in self.failed:  # the object is gone: the users have nothing to push
                    f = self.failed[i]
                    raise RunError(
                        f"the server (peer {i}) failed at step {f['last_step']} ({f['exit_how']}): "
                        f"a {self.cfg['scheme']} run has no object without it (the users are stopped, "
                        "their views hold its last state)"
                    )
            alive = [i for i in range(self.n) if i not in self.failed]
            phases = [statuses.get(i, {}).get("phase") for i in range(self.n)]
            self.stop_diverged(statuses, alive, phases)
            if all(phases[i] in ("done", "stopped", "diverged") for i in alive):
                stopped = [i for i in alive if phases[i] == "stopped"]
                if stopped and not self.diverged:
                    raise RunError(f"peers {stopped} stopped early")
                return
            total = sum(int(statuses.get(i, {}).get("step", 0)) for i in alive)
            if total != last_total:
                last_total, last_change = total, now
            elif now - last_change > STALL_S:
                steps = [statuses.get(i, {}).get("step") for i in range(self.n)]
                waiting = {i: statuses.get(i, {}).get("waiting_for") for i in alive}
                raise RunError(f"no progress for {STALL_S:g} s (steps {steps}; waiting for {waiting})")
            if now > deadline:
                raise RunError(f"not done {duration + grace:g} s after the start (phases {phases})")

    def stop_diverged(self, statuses: dict[int, dict], alive: list[int], phases: list) -> None:
        """Once a peer's copy diverged at step K, stop the others as soon as each has run step K (in
        lockstep a peer behind has every state it needs to get there, and then waits for the diverged
        one): the trace, cut to the steps every peer ran, then holds the crossing."""
        crossed = [i for i in alive if phases[i] == "diverged"]
        if not crossed or self.diverged_stop_sent:
            return
        self.diverged = crossed
        k = min(int(statuses[i].get("step") or 0) for i in crossed)
        ended = ("diverged", "done", "stopped", "failed")
        if all(phases[i] in ended or int(statuses.get(i, {}).get("step") or 0) >= k for i in alive):
            assert self.plane is not None
            self.plane.stop()  # past here the run could only show overflow
            self.diverged_stop_sent = True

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
            wait_s = 1.2 if self.interrupted else 5.0 if self.error else FETCH_WAIT_S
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
        """summary.json's content, with the verdict and the exit status."""
        exit_codes = self.group.exit_codes() if self.group else {i: None for i in range(self.n)}
        statuses = self.plane.statuses() if self.plane else {}
        for i, f in self.failed.items():
            if i in self.external:
                continue
            if f.get("exit") is None:
                f["exit"] = exit_codes.get(i)
            # Said again from the newest status: the peer's last one, with its error, can come in
            # after its exit was noticed (a stalled peer was killed by us: the stall is the cause).
            if not f.get("stalled"):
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
        self.outcomes(summary, statuses)
        load = (os.getloadavg()[0], os.cpu_count() or 1) if hasattr(os, "getloadavg") else None
        summary["health"] = health(summary, steal_between(*self.ticks), self.max_miss_rate, load)
        self.judge(summary)
        return RunResult(summary, trace, self.results)

    def outcomes(self, summary: dict[str, Any], statuses: dict[int, dict]) -> None:
        """Every peer's ``outcome`` (orchestrator.report.outcome) into summary.json's ``peers``."""
        mem = membership(self.cfg)
        n_steps = int(summary["n_steps_planned"])
        for p in summary["peers"]:
            i = p["index"]
            status = statuses.get(i) or {}
            p["outcome"] = peer_outcome(
                phase=status.get("phase"),
                step=int(status.get("step") or 0),
                started=self.started,
                failed=self.failed.get(i),
                interrupted=self.interrupted,
                diverged_run=bool(self.diverged),
                join=mem.joins[i],
                leave=mem.leaves[i],
                n_steps=n_steps,
            )

    def judge(self, summary: dict[str, Any]) -> None:
        """The verdict, the stragglers, what was rejected, and the exit status, into ``summary``."""
        plane = self.plane
        _, refused, intruders = plane.admissions() if plane else ({}, [], [])
        digest = plane.digest if plane else ""
        found = verdict.admission_problems(refused, intruders)
        if self.started:
            found = verdict.problems(
                summary, self.results, digest=digest, failed=self.failed, refused=refused, intruders=intruders
            )
        status = (
            ExitStatus.INTERRUPTED
            if self.interrupted
            else ExitStatus.RUN_FAILED
            if self.error and not self.failed
            else ExitStatus.PEER_FAILED
            if self.failed
            else ExitStatus.INVALID_RESULT
            if found
            else ExitStatus.OK
        )
        if status == ExitStatus.INVALID_RESULT:
            summary["error"] = "; ".join(p["detail"] for p in found)
        shares = verdict.waited_shares(self.results, self.n) if self.started else [None] * self.n
        for p, share in zip(summary["peers"], shares, strict=True):
            p["waited_for_share"] = share  # lockstep: of the others' wall time, spent waiting for this peer
        summary["stragglers"] = verdict.stragglers(shares)
        summary["verdict"] = {"ok": status == ExitStatus.OK, "problems": found}
        summary["config_digest"] = digest
        summary["refused"] = refused
        summary["intruders"] = intruders
        summary["orchestrator_rejected"] = plane.rejected_counts() if plane else {}
        summary["orchestrator_pauses_s"] = list(self.pauses_s)
        summary["logs_lost"] = {str(i): v for i, v in sorted(self.logs_lost.items())}
        summary["orchestrator_endpoints"] = list(self.listen)  # where the run's sessions dialled (docs/wire.md)
        summary["exit_status"] = int(status)


def process_state(pid: int) -> str:
    """The state of process ``pid`` as psutil names it ("stopped", "running", "sleeping", …; "gone")."""
    import psutil

    try:
        return str(psutil.Process(pid).status())
    except psutil.Error:
        return "gone"
