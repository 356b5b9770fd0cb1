"""`peer`: one user site as its own OS process, stepping its SVO copy at 1 kHz over Zenoh.

Normally launched by ``orchestrator run``; a peer on another host is started by hand with
only the run id, its index, an endpoint of the orchestrator and a copy of the run's
credentials file (see docs/distributed.md)::

    peer --run-id R --index 2 --connect tcp/10.0.0.1:7447 --listen tcp/0.0.0.0:7448 --credentials FILE

Protocol (keys from network.wire.keys, messages from network.wire.control, all under
``haptic/<run>/``):

1. open the session (authenticated with ``--credentials`` or $HAPTIC_CREDENTIALS),
   subscribe to ``svo/*``, ``ctl/*`` and the liveliness tokens, declare the ``trace/<i>``
   queryable; wait for the orchestrator's session (``--connect-timeout``), fetch the
   resolved config from its queryable ``config`` (unless ``--config FILE``, a resolved
   config as JSON); ask to join (``join/<i>``, with the config's digest: refused if the
   index is taken or the config differs, exit status 11); build the site; then declare the
   liveliness token ``alive/<i>``.
2. publish ``status/<i>`` (JSON) ~10 Hz: phase ``joining`` until the tokens of every other
   peer are seen, then ``ready``; ``running`` with step, misses, lateness; ``done``.
3. ``ctl/start`` {"start_ns": t} (the peer clock, ns: the common start time) starts the loop;
   ``ctl/stop`` ends it early (the trace so far is kept); ``ctl/exit`` ends the process.
4. at the end the ``trace/<i>`` queryable serves the recorded arrays and statistics
   (msgpack, network.wire.control.trace_message), until ``ctl/exit``, the orchestrator's token
   ``alive/orchestrator`` goes away, or ``--linger`` seconds pass.

The peer exits by itself when the orchestrator is gone: at once when (launched locally,
``--parent-pid``) the parent process dies (PR_SET_PDEATHSIG on Linux, plus a parent-pid
check); after :data:`ORCHESTRATOR_WAIT_S` when only its liveliness token went (it may be
paused or cut off: the peer keeps running, keeps its result and serves it if the
orchestrator comes back in time).

Once it is leaving (its run is over, or SIGTERM came), a peer is gone within
:data:`EXIT_GRACE_S` whatever its shutdown does: a hung session close or a lock held when the
signal came ends with every thread's traceback in its log and exit status 1, not a process
that outlives its orchestrator.
"""

from __future__ import annotations

import argparse
import ctypes
import faulthandler
import gc
import json
import math
import os
import resource
import signal
import sys
import time

from haptic_coop.network.auth import CREDENTIALS_ENV, CredentialsError
from haptic_coop.network.shim.inbox import Inbox, period_ns
from haptic_coop.network.shim.schedule import NEVER
from haptic_coop.network.transport import free_port, loopback_endpoint, use_site_runtime
from haptic_coop.network.wire import control as proto
from haptic_coop.network.wire import keys
from haptic_coop.peer.device.driver import DeviceError
from haptic_coop.peer.device.safety import SafeDevice, from_config
from haptic_coop.peer.model.membership import membership
from haptic_coop.peer.model.params import DEVICE_MODEL, device_driver, initial_state, users_of
from haptic_coop.peer.model.params import n_steps as config_steps
from haptic_coop.peer.model.site import inbox_terms, senders_of
from haptic_coop.peer.process.clock import RealtimeClock, tune_for_realtime
from haptic_coop.peer.process.link import PeerLink
from haptic_coop.peer.process.loops import Site, progress, run_lockstep, run_realtime
from haptic_coop.peer.process.recorder import Recorder, RowSink

JOIN_STATUS_S = 0.1  # status period while joining and lingering [s]
# A peer whose orchestrator's token went away waits this long for it to come back before
# giving up [s]: a paused (SIGSTOP) or briefly unreachable orchestrator does not cost the run.
ORCHESTRATOR_WAIT_S = 60.0
DEVICE_SWITCH_INTERVAL_S = 0.0005  # the GIL's switch interval with a device that is read (open_device)
# From the moment a peer leaves to its end, at most this long [s] (a clean close takes well under
# a second; the tether's SIGTERM → SIGKILL grace is shorter, so a remote peer is ended by that first).
EXIT_GRACE_S = 5.0


class UsageError(ValueError):
    """A command-line value that does not fit (the index against the config, ...): exit status 2."""


class Refused(RuntimeError):
    """The orchestrator refused the join (exit status REFUSED)."""


def say(text: str, err: bool = False) -> None:
    """One line on stdout/stderr; a write error (a closed pipe, a full disk) never costs the run."""
    try:
        print(text, file=sys.stderr if err else sys.stdout, flush=True)
    except (OSError, ValueError):
        pass


class PeerProcess:
    """One user site from start to exit: session, config, join, loop, result, serving the trace."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.run_id = keys.check_run_id(args.run_id)
        self.index = int(args.index)
        self.fault = parse_fault(args.fault)
        self.link: PeerLink | None = None
        self.site: Site | None = None
        self.sink: RowSink | None = None
        self.device: SafeDevice | None = None  # a device a driver reads (peer.device); None: the model's
        self.clock: RealtimeClock | None = None
        self.cfg: dict = {}
        self.n_steps = 0
        self.clock_kind = "realtime"
        self.sched_policy = "other"
        self.error: str | None = None
        self.cpu_s = 0.0  # the process's CPU time (all threads) during the loop [s]
        self.blocked_ns: list[int] = []  # lockstep: per user j, ns blocked waiting for j's state

    # ------------------------------------------------------------ setup

    def session_args(self) -> tuple[dict, list[str], list[str]]:
        """(zenoh section, listen, connect) of this peer's session: listen defaults to one
        ``tcp/127.0.0.1:<free port>``, multicast scouting stays off unless the section asks."""
        args = self.args
        listen = args.listen or [loopback_endpoint(free_port())]
        # The session starts before the config is fetched, so the zenoh section (mode,
        # extra connect endpoints, raw options) comes on the command line: --zenoh JSON.
        zenoh_cfg = json.loads(args.zenoh) if args.zenoh else {}
        if args.mode:
            zenoh_cfg["mode"] = args.mode
        connect = list(args.connect)
        if self.fault.get("unreachable"):  # fault injection: a wrong orchestrator endpoint
            connect, zenoh_cfg = [loopback_endpoint(free_port())], {**zenoh_cfg, "connect": []}
        return zenoh_cfg, listen, connect

    def connect_timeout(self) -> float:
        a = self.args
        return a.connect_timeout if a.connect_timeout is not None else a.join_timeout

    def read_config(self, link: PeerLink) -> dict:
        if self.args.config:
            # A resolved config, as JSON: validation is the orchestrator's job, and a peer
            # never imports the orchestrator. A run's summary.json carries one under "config".
            try:
                with open(self.args.config, encoding="utf-8") as f:
                    doc = json.load(f)
            except (OSError, ValueError) as exc:
                raise UsageError(f"--config {self.args.config}: cannot read it ({exc})") from None
            cfg = doc["config"] if isinstance(doc, dict) and isinstance(doc.get("config"), dict) else doc
            if not isinstance(cfg, dict) or "users" not in cfg:
                raise UsageError(f"--config {self.args.config}: not a resolved config (no users)")
            self.check_index(cfg)  # before waiting: a wrong command line is said at once
            link.wait_for_orchestrator(self.connect_timeout())
            return cfg
        cfg = link.fetch_config(self.connect_timeout(), self.args.join_timeout)
        self.check_index(cfg)
        return cfg

    def check_index(self, cfg: dict) -> None:
        n = len(users_of(cfg))
        if not 0 <= self.index < n:
            raise UsageError(f"--index must be in 0 … {n - 1} (the config has {n} users), got {self.index}")

    def join_run(self, link: PeerLink, cfg: dict) -> None:
        """Ask the orchestrator for this index with the config's digest; Refused if it says no."""
        accepted, reason = link.join(proto.config_digest(cfg), self.args.join_timeout)
        if not accepted:
            raise Refused(f"refused by the orchestrator: {reason}")

    def setup(self) -> PeerLink:
        """Open the session, read the config, join, build the site (inbox, recorder), then announce."""
        zenoh_cfg, listen, connect = self.session_args()
        link = self.link = PeerLink(
            run_id=self.run_id,
            index=self.index,
            zenoh_cfg=zenoh_cfg,
            listen=listen,
            connect=connect,
            credentials_file=self.args.credentials or os.environ.get(CREDENTIALS_ENV) or None,
        )
        cfg = self.cfg = self.read_config(link)
        n = len(users_of(cfg))
        heard = senders_of(cfg, self.index)
        if len(heard) == 1 < n - 1:  # one sender of several (a user of a server): its states alone reach here
            link.listen_to(heard[0])
        self.join_run(link, cfg)
        link.n_users = n
        self.n_steps = config_steps(cfg)
        self.clock_kind = cfg.get("clock", "realtime")
        init = initial_state(cfg, self.index)
        members = membership(cfg)
        unheard, slot = inbox_terms(cfg, self.index)
        inbox = Inbox(
            self.run_id,
            self.index,
            n,
            cfg["network"],
            float(cfg["rate_hz"]),
            self.n_steps,
            initial=unheard,
            # a late joiner sends nothing before its join, a node that is no sender of this one nothing at all
            first_steps={
                **{s: members.joins[s] for s in range(n) if members.late(s)},
                **{s: NEVER for s in range(n) if s != self.index and s not in heard},
            },
            slot=slot,
        )
        # Rows go to the spool file when there is one (a peer on the orchestrator's machine), else
        # on rows/<i>; the publisher also takes over if the spool cannot be written.
        # rows published while the orchestrator is away would reach nobody: held until it is back
        self.sink = RowSink(self.args.spool, link.rows_pub.put, away=lambda: link.signals.orchestrator_absent()[0] > 0)
        rec = Recorder(self.n_steps, n, self.index, init if members.has_state(self.index, 0) else None, self.sink)
        site = self.site = Site(
            run_id=self.run_id,
            index=self.index,
            cfg=cfg,
            inbox=inbox,
            recorder=rec,
            publish=link.state_pub.put,
            lockstep=self.clock_kind == "lockstep",
            raise_at=self.fault.get("raise_at"),
            device=self.open_device(cfg),
        )
        link.on_gone = site.on_gone
        for j in link.signals.gone():  # declared dead before the site existed
            site.on_gone(j)
        link.announce()
        return link

    def open_device(self, cfg: dict) -> SafeDevice | None:
        """This user's device if a driver reads it (peer.device), opened with force zero; None: the model's."""
        user = users_of(cfg)[self.index]
        if device_driver(user) == DEVICE_MODEL:
            return None
        global _DEVICE
        # A driver's servo callback run by its SDK's own thread (the Touch's scheduler) waits for the
        # GIL: at CPython's 5 ms switch interval a 1 kHz servo tick could wait five periods for it.
        sys.setswitchinterval(DEVICE_SWITCH_INTERVAL_S)
        device = from_config(user["device"], rate_hz=float(cfg["rate_hz"]), user=self.index, base_dir=os.getcwd())
        _DEVICE = self.device = device.open()
        return device

    def orphaned(self) -> bool:
        """The orchestrator is gone: the launching process died, or its token has been away
        for more than ORCHESTRATOR_WAIT_S."""
        if self.args.parent_pid is not None and os.getppid() != self.args.parent_pid:
            return True
        link = self.link
        return link is not None and link.signals.orchestrator_absent()[0] > ORCHESTRATOR_WAIT_S

    def join(self, link: PeerLink, site: Site) -> bool:
        """Announce status until every other peer is seen and ``ctl/start`` arrives."""
        others = set(range(link.n_users)) - {self.index}
        sig = link.signals
        deadline = time.monotonic() + self.args.join_timeout
        sent_at, sent_phase = 0.0, None
        while not sig.started.is_set():
            if self.orphaned():
                sig.request_stop()
                return False
            link.phase = "ready" if others <= set(link.peers_seen()) else "joining"
            now = time.monotonic()
            # at once when ready (a token's arrival wakes this loop), else every JOIN_STATUS_S
            if link.phase != sent_phase or now - sent_at >= JOIN_STATUS_S:
                link.status(**progress(site, link, 0))
                sent_at, sent_phase = now, link.phase
            if now > deadline:
                self.error = f"not started within {self.args.join_timeout:g} s (peers seen: {link.peers_seen()})"
                return False
            sig.wake.wait(JOIN_STATUS_S)  # set on ctl/start, a token come or gone, a stop
            sig.wake.clear()
        return not sig.stop_requested

    # ------------------------------------------------------------ the run

    def loop(self, link: PeerLink, site: Site) -> None:
        """The run itself, with the collector off (a collection pause would stall the 1 kHz loop)."""
        gc.collect()
        gc.disable()
        cpu0 = time.process_time()
        try:
            if self.clock_kind == "lockstep":
                self.blocked_ns = [0] * link.n_users
                link.start_ticker()
                try:
                    run_lockstep(site, link, self.n_steps, self.orphaned, blocked_ns=self.blocked_ns)
                finally:
                    link.stop_ticker()
            else:
                start_ns = link.signals.start_ns
                assert start_ns is not None  # join() returned True: ctl/start arrived
                site.inbox.start_ns = start_ns  # arrivals after a step's deadline count as late from now on
                self.sched_policy = tune_for_realtime()
                self.clock = RealtimeClock(start_ns, period_ns(self.cfg["rate_hz"]))
                run_realtime(site, link, self.clock, self.n_steps, float(self.cfg["rate_hz"]), self.orphaned)
        finally:
            if self.device is not None:  # force zero before anything else: the run is over, however
                self.device.estop("the run ended")
            self.cpu_s = time.process_time() - cpu0
            gc.enable()

    def run(self) -> int:
        link = self.setup()
        site = self.site
        assert site is not None
        if not self.join(link, site):
            link.phase = "stopped"
            link.status(**progress(site, link, 0), error=self.error)
            if self.orphaned():
                say(f"peer {self.index}: the orchestrator is gone; exiting", err=True)
                return proto.PeerExit.ORPHANED
            if self.error:
                say(f"peer {self.index}: error: {self.error}", err=True)
                return proto.PeerExit.ERROR
            return proto.PeerExit.OK  # told to stop or exit before the start
        link.phase = "running"
        link.running = True
        link.status(**progress(site, link, 0))
        say(f"peer {self.index}: running ({self.clock_kind}, {self.n_steps} steps)")
        site.rec.flush()  # row 0 (the initial state): even a peer killed at once has a trace
        t_wall = time.monotonic()
        if self.device is not None:
            self.device.arm()  # force output on, through the ramp
        try:
            self.loop(link, site)
        except BaseException as exc:  # an error in the loop, or SIGTERM: say so, keep the rows
            link.phase = "failed"
            self.error = f"{type(exc).__name__}: {exc}"
            site.rec.flush()
            try:
                link.status(**progress(site, link, self.misses()), error=self.error)
            except Exception:  # noqa: BLE001 — the session may be gone; the exception below says why
                pass
            raise
        site.rec.flush()
        wall_s = time.monotonic() - t_wall
        if site.diverged_at is not None:
            link.phase = "diverged"
            say(f"peer {self.index}: diverged at step {site.diverged_at} (|x| past 1e6 m or not finite)")
        else:
            link.phase = "done" if site.rec.steps_counted == self.n_steps else "stopped"
        link.result = self.pack_result(link, site, wall_s)
        link.status(**progress(site, link, self.misses()))
        return self.linger(link, site)

    def linger(self, link: PeerLink, site: Site) -> int:
        """Serve the trace until told to exit, the orchestrator goes away, or --linger passes."""
        sig = link.signals
        deadline = time.monotonic() + self.args.linger
        last = 0.0
        while not sig.exit_requested and not self.orphaned() and time.monotonic() < deadline:
            site.rec.sink.release()  # the rows held while the orchestrator was away, once it is back
            if time.monotonic() - last > 5 * JOIN_STATUS_S:
                last = time.monotonic()
                link.status(**progress(site, link, self.misses()))
            sig.wake.wait(JOIN_STATUS_S)
            sig.wake.clear()
        if self.orphaned() and not sig.exit_requested:
            say(f"peer {self.index}: the orchestrator is gone (no trace fetched); exiting", err=True)
            return proto.PeerExit.ORPHANED
        return proto.PeerExit.OK

    def misses(self) -> int:
        return self.clock.misses if self.clock else 0

    def pack_result(self, link: PeerLink, site: Site, wall_s: float) -> bytes:
        """The trace reply: stats, per-link statistics, rejected payloads; the rows are with the
        orchestrator already (spool or rows/<i>)."""
        rec = site.rec
        _, absent_s = link.signals.orchestrator_absent()
        stats = {
            "index": self.index,
            "pid": os.getpid(),
            "clock": self.clock_kind,
            "config_digest": link.digest,
            "steps": rec.steps_counted,
            "rows_sent": rec.sent_rows,  # rows 0 … rows_sent-1 went to the sink
            "n_steps": self.n_steps,
            "deadline_misses": self.misses(),
            "messages_sent": site.sent,
            "messages_received": site.received,
            "batches_sent": site.batches,
            "sched": self.sched_policy,
            "wall_s": wall_s,
            "cpu_s": self.cpu_s,
            "interrupted": rec.steps_counted < self.n_steps,
            "orphaned": self.orphaned(),
            "orchestrator_absent_s": absent_s,
            "error": self.error,
            "gone": link.signals.gone(),
            "dropped": site.drops_in_run(),  # peer -> first update without it
            "ctl_rejected": sum(link.signals.rejected().values()),
            "spool_error": rec.sink.spool_error,
            "peak_rss_kb": peak_rss_kb(),
            "blocked_s": [ns / 1e9 for ns in self.blocked_ns],
        }
        try:
            links = site.inbox.link_stats()
        except Exception as exc:  # noqa: BLE001 — the stats must never cost the trace
            links = [{"error": repr(exc)}]
        rejected = {**site.inbox.rejected(), **link.signals.rejected()}
        return proto.trace_message(stats, links, rejected, {})

    def close(self) -> None:
        if self.device is not None:
            self.device.close()  # force zero, then the driver
        if self.sink is not None:
            self.sink.close()
        if self.link is not None:
            self.link.close()


def peak_rss_kb() -> int:
    """This process's peak resident memory [kB]: Linux's VmHWM (of this program: getrusage's
    ru_maxrss keeps the high-water mark of the process it was forked from, here the
    orchestrator, across exec), else ru_maxrss."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


# ---------------------------------------------------------------- command line


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not the usage block
        self.exit(proto.PeerExit.USAGE, f"{self.prog}: error: {message}\n")


def _seconds(text: str) -> float:
    """A duration [s]: finite and > 0 (a NaN would never compare greater than a clock)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be finite and > 0 seconds, got {text!r}")
    return value


def _seconds_or_zero(text: str) -> float:
    if text.strip() in ("0", "0.0"):
        return 0.0
    return _seconds(text)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="peer", description="One user site of a haptic-coop run (see README).")
    p.add_argument("--run-id", required=True, help="the run's id, as printed by `orchestrator run`")
    p.add_argument("--index", required=True, type=int, help="this site's user index, 0-based")
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447 (the orchestrator's); repeatable",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on (default: tcp/127.0.0.1:<free port>); repeatable",
    )
    p.add_argument("--mode", choices=["peer", "client"], help="Zenoh mode (default: the --zenoh section's, else peer)")
    p.add_argument(
        "--zenoh",
        metavar="JSON",
        help="the config's zenoh section as JSON (mode, connect, multicast_scouting, options)",
    )
    p.add_argument(
        "--config", help="read the resolved config (JSON, e.g. a run's summary.json) instead of asking the orchestrator"
    )
    p.add_argument(
        "--credentials",
        metavar="FILE",
        help=f"this process's secret file, written by the orchestrator into the run's folder, mode 0600: the run's "
        f"credentials (security.mode usrpwd) or this node's identity/peer-<i>.json (tls); "
        f"copy it to this host; default: ${CREDENTIALS_ENV}. Without it no run's session lets this peer in",
    )
    p.add_argument("--parent-pid", type=int, help="exit when this process (the launcher) dies")
    p.add_argument(
        "--join-timeout", type=_seconds, default=60.0, help="seconds to wait for the config, the join and the start"
    )
    p.add_argument(
        "--connect-timeout",
        type=_seconds,
        default=None,
        help="seconds to wait for a session with the orchestrator (default: --join-timeout); once it is up, "
        "the config and the start are waited for until --join-timeout",
    )
    p.add_argument("--fault", help=argparse.SUPPRESS)  # tests: raise_at:K, unreachable
    p.add_argument("--linger", type=_seconds_or_zero, default=120.0, help="seconds to serve the trace after the run")
    p.add_argument(
        "--spool",
        help="append the recorded rows to this file (a peer on the orchestrator's machine) instead of publishing them",
    )
    return p


def parse_fault(spec: str | None) -> dict:
    """Fault injection for the tests: ``raise_at:K`` (an exception in the loop at update K),
    ``unreachable`` (connect to a dead endpoint instead of the orchestrator's); comma-separated."""
    out: dict = {}
    for part in (spec or "").split(","):
        name, _, value = part.strip().partition(":")
        if name == "raise_at":
            out[name] = int(value)
        elif name == "unreachable":
            out[name] = True
        elif name:
            raise ValueError(f"unknown --fault {name!r}")
    return out


def _set_parent_death_signal(parent_pid: int) -> None:
    """Linux: SIGTERM when the parent dies; then make sure it is still alive (race)."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:
        sys.exit(proto.PeerExit.ORPHANED)


def leave_within(grace_s: float | None = None) -> None:
    """Make sure this process ends within ``grace_s`` (None: :data:`EXIT_GRACE_S`).

    faulthandler's watchdog is a C thread that needs neither the GIL nor the main thread, so it
    also ends a process stuck in native code (tracebacks of every thread to stderr, then
    ``_exit(1)``). Arming it again restarts the count."""
    faulthandler.dump_traceback_later(EXIT_GRACE_S if grace_s is None else grace_s, exit=True)


_DEVICE: SafeDevice | None = None  # this process's device, if a driver reads it: zeroed first on a signal


def _zero_device() -> None:
    if _DEVICE is not None:
        _DEVICE.estop("signal")


def _terminate(signum, frame):
    _zero_device()
    leave_within()
    raise SystemExit(128 + signum)


def _interrupt(signum, frame):
    _zero_device()
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    use_site_runtime()
    args = build_parser().parse_args(argv)
    if args.parent_pid is not None:
        _set_parent_death_signal(args.parent_pid)
    try:
        keys.check_run_id(args.run_id)
        if args.index < 0:
            raise UsageError(f"--index must be >= 0, got {args.index}")
    except ValueError as exc:
        say(f"peer: error: {exc}", err=True)
        return proto.PeerExit.USAGE
    # SIGTERM (launcher's kill, PDEATHSIG) → an orderly stop through SystemExit.
    signal.signal(signal.SIGTERM, _terminate)
    signal.signal(signal.SIGINT, _interrupt)  # a device's force goes to zero before anything else
    peer = PeerProcess(args)
    try:
        return int(peer.run())
    except KeyboardInterrupt:
        return 130
    except SystemExit as exc:
        return int(exc.code or 0)
    except (UsageError, CredentialsError, DeviceError) as exc:
        say(f"peer {args.index}: error: {exc}", err=True)
        return proto.PeerExit.USAGE
    except Refused as exc:
        say(f"peer {args.index}: error: {exc}", err=True)
        return proto.PeerExit.REFUSED
    except Exception as exc:  # noqa: BLE001 — one line on stderr, the status says it failed
        say(f"peer {args.index}: error: {type(exc).__name__}: {exc}", err=True)
        if os.environ.get("HAPTIC_DEBUG"):
            raise
        return proto.PeerExit.ERROR
    finally:
        leave_within()  # the close and the interpreter's own exit included
        peer.close()


if __name__ == "__main__":
    sys.exit(main())
