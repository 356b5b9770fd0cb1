"""Launching and supervising the N peer processes of a run, on this machine or on other hosts.

A :class:`Launcher` (one per ``hosts[i].launch``) says how a peer's process is started and
stopped: ``local`` (a subprocess), ``netns`` (``ip netns exec NAME …``: the same subprocess
inside a network namespace; ``ip`` execs the peer, so it is still our child) and ``ssh``
(``ssh [options] [user@]host …`` running the installed peer there under
``peer.process.tether``, which ends it when the ssh session's stdin closes). Every launched
process is in its own process group (a Ctrl-C in the terminal reaches only the orchestrator,
which then stops the peers in order and still collects what they recorded). With the kernel's
autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``, on by default on desktop
Linux) a session is a scheduling group, and which is better depends on the clock (measured
here, 2 cores, docs/distributed.md): in lockstep, where a peer waits for its neighbours'
states every step, local peers share the orchestrator's session (``shared_scheduling``): each
in a session of its own made 8 peers 1.4-1.7× slower, a woken peer waiting on the group
scheduler; in realtime each keeps a session, and so a fair share, of its own (4 peers in one
group missed 0.4-3.8 % of their deadlines, in their own 0.07-1.0 %).
A peer whose parent is the orchestrator (local, netns) gets ``--parent-pid``
(PR_SET_PDEATHSIG + a parent check on its side); an ssh peer's tether does the same for it
remotely; and every peer leaves when the orchestrator's liveliness token goes.
:meth:`PeerGroup.kill` (called from ``__exit__``, atexit, and on SIGTERM/SIGHUP via
:func:`install_signal_handlers`) asks every launcher to stop its peer, then SIGKILLs the
process groups left.

Supervision is by the launcher process's exit code (the peer's own for local and netns; for
ssh the remote peer's, relayed by ssh, or 255 when ssh itself failed) together with the
liveliness tokens the control plane watches: :meth:`PeerGroup.exited` lists the peers that
ended and how, so a caller can tell "peer 2 died with status 1 at step 812" from "never came".

A peer's output goes through a pipe to the orchestrator (orchestrator.engine.logs), which
writes ``peer-<i>.log``: a log that cannot be written (a full disk) never costs a peer. The
run's credentials reach a peer without a command line: local and netns peers get the file's
path in $HAPTIC_CREDENTIALS; an ssh peer gets its content in the tether's preamble, which
writes it to a private file there (peer.process.tether).
"""

from __future__ import annotations

import atexit
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, ClassVar, Mapping, Sequence

from haptic_coop.network.auth import CREDENTIALS_ENV
from haptic_coop.orchestrator.config.hosts import LAUNCHES
from haptic_coop.orchestrator.engine.logs import LogPump, error_line

# After the user's own ssh options (ssh keeps an option's first value, so theirs win): no
# password prompt (there is no terminal), and a dead connection ends ssh within ~6 s, which
# the orchestrator then sees as the launcher's exit.
# The modules a host runs (``python -m …``): the peer, and over ssh the tether around it.
PEER_MODULE = "haptic_coop.peer"
TETHER_MODULE = "haptic_coop.peer.process.tether"
SSH_DEFAULT_OPTIONS = ("-o", "BatchMode=yes", "-o", "ServerAliveInterval=2", "-o", "ServerAliveCountMax=3")
SSH_FAILED = 255  # ssh's own status when it could not connect or the connection dropped
# Every peer's log is line by line; Zenoh's own log is errors only unless the user's RUST_LOG
# says otherwise (it stays in the log file; error messages quote the peer's own line).
BASE_ENV = {"PYTHONUNBUFFERED": "1", "RUST_LOG": "error"}
# How long an exited peer's last output may take to come through its pipe before its error is quoted [s].
LAST_WORDS_S = 1.0


@dataclass(frozen=True)
class Launcher:
    """How one peer process is started on its host and asked to stop: here, a local subprocess.

    The interface PeerGroup uses: :meth:`command` (the argv run on this machine for the
    peer's options), :meth:`start` (spawn it with extra environment ``env`` and output to
    ``out``), :meth:`terminate` (ask it to end), :meth:`describe_exit` (what an exit status
    of the launcher process means beyond the peer's own), ``parent_is_us`` (whether the
    peer's parent process is the orchestrator, so ``--parent-pid`` applies).

    Handing a peer something that must not appear on any command line (per-run credentials,
    say): put it in ``env`` (a variable, or the path of a file holding it). ``local`` and
    ``netns`` pass ``env`` to the process directly (same file system: a path works as is);
    ``ssh`` sends it as the first line of the session's stdin, which the remote tether reads
    before it starts the peer, so a file's content can travel the same way (one more key in
    that line, which the tether writes to a private file whose path it puts in the peer's
    environment) without reworking this interface.
    """

    python: str | None = None  # the interpreter with haptic-coop installed (None: this one)
    name: ClassVar[str] = "local"
    parent_is_us: ClassVar[bool] = True
    shares_files: ClassVar[bool] = True  # the peer sees this machine's files (its rows go to a spool file here)

    def interpreter(self) -> str:
        return self.python or sys.executable

    def where(self) -> str:
        return "this machine"

    def peer_argv(self, peer_args: Sequence[str]) -> list[str]:
        """The peer's own argv on its host (``python -m haptic_coop.peer ...``; ``peer ...`` by hand is the same)."""
        return [self.interpreter(), "-m", PEER_MODULE, *peer_args]

    def command(self, peer_args: Sequence[str]) -> list[str]:
        return self.peer_argv(peer_args)

    def start(
        self,
        peer_args: Sequence[str],
        env: Mapping[str, str],
        out: IO[bytes] | int,
        files: Mapping[str, str] | None = None,
        *,
        shared_scheduling: bool = False,
    ) -> subprocess.Popen:
        """``files``: {variable: content} for a peer that cannot read this machine's files (unused here).
        ``shared_scheduling``: a process group in this session (one autogroup with the orchestrator),
        else a session of its own (module docstring)."""
        group: dict[str, Any] = {"process_group": 0} if shared_scheduling else {"start_new_session": True}
        return subprocess.Popen(
            self.command(peer_args),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**BASE_ENV, **os.environ, **env},
            close_fds=True,
            **group,
        )

    def terminate(self, popen: subprocess.Popen) -> None:
        _signal_group(popen.pid, signal.SIGTERM)

    def describe_exit(self, rc: int | None) -> str | None:
        return None


@dataclass(frozen=True)
class NetnsLauncher(Launcher):
    """``ip netns exec NAME python -m haptic_coop.peer …``: a local peer inside network namespace NAME
    (``ip`` switches namespace and execs the peer: the process, its pid and its exit status
    are the peer's own). Needs root (CAP_SYS_ADMIN)."""

    netns: str = ""
    name: ClassVar[str] = "netns"

    def where(self) -> str:
        return f"network namespace {self.netns}"

    def command(self, peer_args: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.netns, *self.peer_argv(peer_args)]

    def describe_exit(self, rc: int | None) -> str | None:
        if rc == SSH_FAILED:  # ip's own failure status: the namespace could not be entered
            return f"status 255: ip netns exec {self.netns} failed (no such namespace? not root?), or the peer's"
        return None


@dataclass(frozen=True)
class SshLauncher(Launcher):
    """``ssh [options] -- [user@]host 'python -m haptic_coop.peer.process.tether -- python -m haptic_coop.peer …'``.

    The ssh client is our child; its stdin is a pipe the orchestrator holds open (never
    written after the first line), so the remote tether ends the peer when the orchestrator
    closes it (:meth:`terminate`), when the orchestrator dies (the pipe closes), or when the
    connection drops. ssh relays the peer's output (its log) and its exit status."""

    destination: str = ""
    options: tuple[str, ...] = ()
    name: ClassVar[str] = "ssh"
    parent_is_us: ClassVar[bool] = False
    shares_files: ClassVar[bool] = False  # another machine: the rows are published on rows/<i>

    def interpreter(self) -> str:
        return self.python or "python3"

    def where(self) -> str:
        return f"ssh {self.destination}"

    def command(self, peer_args: Sequence[str]) -> list[str]:
        remote = [self.interpreter(), "-m", TETHER_MODULE, "--", *self.peer_argv(peer_args)]
        return ["ssh", *self.options, *SSH_DEFAULT_OPTIONS, "--", self.destination, shlex.join(remote)]

    def start(
        self,
        peer_args: Sequence[str],
        env: Mapping[str, str],
        out: IO[bytes] | int,
        files: Mapping[str, str] | None = None,
        *,
        shared_scheduling: bool = False,
    ) -> subprocess.Popen:
        """``files``: {variable: content}: the tether writes each to a private file, its path in the variable.
        (``shared_scheduling`` does not apply: the ssh client is not the peer; the peer runs on its host.)"""
        popen = subprocess.Popen(
            self.command(peer_args),
            stdin=subprocess.PIPE,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            close_fds=True,
        )
        assert popen.stdin is not None
        try:
            preamble = {"env": {**BASE_ENV, **env}, **({"files": dict(files)} if files else {})}
            popen.stdin.write((json.dumps(preamble) + "\n").encode())
            popen.stdin.flush()
        except OSError:  # ssh already gone: its exit status says why
            pass
        return popen

    def terminate(self, popen: subprocess.Popen) -> None:
        """Close the session's stdin: the remote tether ends the peer, then ssh exits by itself."""
        if popen.stdin is not None:
            try:
                popen.stdin.close()
            except OSError:
                pass

    def describe_exit(self, rc: int | None) -> str | None:
        if rc == SSH_FAILED:
            return f"ssh {self.destination} failed (status 255: unreachable, refused, or the connection dropped)"
        if rc is not None and rc < 0:  # the ssh client itself was killed (the remote tether then ends the peer)
            try:
                name = signal.Signals(-rc).name
            except ValueError:
                name = f"signal {-rc}"
            return f"the ssh client to {self.destination} was killed by {name}"
        return None


# one per name in orchestrator.config.hosts.LAUNCHES (tests/test_hosts.py checks they agree)
LAUNCHERS: dict[str, type[Launcher]] = {cls.name: cls for cls in (Launcher, NetnsLauncher, SshLauncher)}


def launcher_for(host: Mapping[str, Any] | None) -> Launcher:
    """The launcher of one resolved ``hosts[i]`` entry (None: local)."""
    host = host or {}
    kind = host.get("launch", "local")
    if kind not in LAUNCHES:
        raise ValueError(f"launch must be one of {LAUNCHES}, got {kind!r}")
    if kind == "netns":
        return NetnsLauncher(python=host.get("python"), netns=host["netns"])
    if kind == "ssh":
        ssh = host["ssh"]
        return SshLauncher(python=host.get("python"), destination=ssh["destination"], options=tuple(ssh["options"]))
    return Launcher(python=host.get("python"))


def peer_args(
    run_id: str,
    index: int,
    connect: Sequence[str],
    listen: Sequence[str] | None = None,
    zenoh_cfg: dict[str, Any] | None = None,
    parent_pid: int | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """The options of one peer (after ``python -m haptic_coop.peer``)."""
    argv = ["--run-id", run_id, "--index", str(index)]
    for ep in connect:
        argv += ["--connect", ep]
    for ep in listen or ():
        argv += ["--listen", ep]
    if zenoh_cfg:
        zc = {k: v for k, v in zenoh_cfg.items() if k != "listen"}
        argv += ["--zenoh", json.dumps(zc, separators=(",", ":"))]
    if parent_pid is not None:
        argv += ["--parent-pid", str(parent_pid)]
    return argv + list(extra)


@dataclass
class PeerPlan:
    """Where and how peer ``index`` runs: its launcher, its listen endpoints, the orchestrator's it connects to."""

    index: int
    launcher: Launcher = field(default_factory=Launcher)
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)  # extra environment (never on a command line over ssh)
    credentials: dict[str, str] | None = None  # the run's credentials file: {"path", "text"}


@dataclass
class PeerProcess:
    index: int
    args: list[str]  # the peer's options
    log_path: Path | None
    launcher: Launcher
    env: dict[str, str] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)  # {variable: content} written remotely (ssh)
    popen: subprocess.Popen | None = None
    external: bool = False  # started by hand elsewhere: not ours to spawn or kill

    @property
    def argv(self) -> list[str]:
        """What runs on this machine (the launcher's command for the peer)."""
        return self.launcher.command(self.args)

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None

    def returncode(self) -> int | None:
        return self.popen.poll() if self.popen else None


_LIVE_GROUPS: list["PeerGroup"] = []


def _kill_all_at_exit() -> None:
    for g in list(_LIVE_GROUPS):
        g.kill()


atexit.register(_kill_all_at_exit)


class PeerGroup:
    """The peers of one run: spawn, watch, stop. Use as a context manager.

    ``plans``: one :class:`PeerPlan` per user (launcher, endpoints). ``external``: indices
    started by hand elsewhere (``--remote``). ``extra_args`` / ``per_peer``: more peer options
    (for every peer / by index). ``shared_scheduling``: local peers in this session (lockstep;
    the module docstring says why)."""

    def __init__(
        self,
        run_id: str,
        plans: Sequence[PeerPlan],
        zenoh_cfg: dict | None = None,
        log_dir: Path | None = None,
        external: Sequence[int] = (),
        extra_args: Sequence[str] = (),
        per_peer: dict[int, Sequence[str]] | None = None,
        shared_scheduling: bool = False,
    ):
        self.run_id = run_id
        self.shared_scheduling = shared_scheduling  # local peers in this session (lockstep), see the module docstring
        self.peers: list[PeerProcess] = []
        for plan in plans:
            i = plan.index
            args = peer_args(
                run_id,
                i,
                plan.connect,
                plan.listen,
                zenoh_cfg,
                os.getpid() if plan.launcher.parent_is_us else None,
                extra=[*extra_args, *(per_peer or {}).get(i, ())],
            )
            log = Path(log_dir) / f"peer-{i}.log" if log_dir else None
            env, files = dict(plan.env), {}
            if plan.credentials is not None:  # a path where the peer sees our files, else the content
                if plan.launcher.shares_files:
                    env[CREDENTIALS_ENV] = plan.credentials["path"]
                else:
                    files[CREDENTIALS_ENV] = plan.credentials["text"]
            self.peers.append(PeerProcess(i, args, log, plan.launcher, env, files, external=i in set(external)))
        self.logs = LogPump()

    def __enter__(self) -> "PeerGroup":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.kill()

    def start(self) -> None:
        _LIVE_GROUPS.append(self)
        for p in self.peers:
            if p.external:
                continue
            p.popen = p.launcher.start(
                p.args, p.env, subprocess.PIPE, p.files, shared_scheduling=self.shared_scheduling
            )
            assert p.popen.stdout is not None
            self.logs.add(p.index, p.popen.stdout, p.log_path)

    def exited(self) -> dict[int, int]:
        """{index: exit status} of the launched peers that have ended so far."""
        out = {}
        for p in self.peers:
            rc = p.returncode()
            if rc is not None:
                out[p.index] = rc
        return out

    def describe_exit(self, index: int, rc: int | None) -> str | None:
        """What the launcher of peer ``index`` says an exit status means (ssh's 255), or None."""
        return self.peers[index].launcher.describe_exit(rc)

    def wait(self, timeout_s: float, skip: set[int] | frozenset[int] = frozenset()) -> bool:
        """Wait for every launched peer (but those in ``skip``) to exit by itself; True if they all did."""
        deadline = time.monotonic() + timeout_s
        for p in self.peers:
            if p.popen is None or p.index in skip:
                continue
            try:
                p.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def kill(self, grace_s: float = 2.0) -> None:
        """Ask every launcher to stop its peer (SIGTERM to its process group; ssh: close the
        session), SIGTERM then SIGKILL what is left after ``grace_s``. Idempotent."""
        live = [p for p in self.peers if p.popen is not None and p.popen.poll() is None]
        for p in live:
            p.launcher.terminate(p.popen)
        deadline = time.monotonic() + grace_s
        for p in live:
            try:
                p.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p.popen.pid, signal.SIGTERM)
                try:
                    p.popen.wait(0.5)
                except subprocess.TimeoutExpired:
                    _signal_group(p.popen.pid, signal.SIGKILL)
                    try:
                        p.popen.wait(2.0)
                    except subprocess.TimeoutExpired:
                        pass
        for p in self.peers:  # stragglers in the groups (a peer's own children, if any)
            if p.popen is not None:
                _signal_group(p.popen.pid, signal.SIGKILL)
                if p.popen.stdin is not None:
                    try:
                        p.popen.stdin.close()
                    except OSError:
                        pass
        if self in _LIVE_GROUPS:
            _LIVE_GROUPS.remove(self)

    def kill_one(self, index: int) -> None:
        """SIGKILL peer ``index``'s process group (a stalled peer: SIGTERM would wait for SIGCONT)."""
        p = self.peers[index]
        if p.popen is not None and p.popen.poll() is None:
            _signal_group(p.popen.pid, signal.SIGKILL)

    def local_pids(self) -> dict[int, int]:
        """{index: pid} of the peers that are processes of this machine started here (local, netns):
        only that process may join as that index."""
        return {p.index: p.pid for p in self.peers if p.pid is not None and p.launcher.parent_is_us}

    def pids(self) -> dict[int, int | None]:
        """{index: process id} of the launched processes (ssh: the ssh client's; None: external, or not started)."""
        return {p.index: p.pid for p in self.peers}

    def exit_codes(self) -> dict[int, int | None]:
        return {p.index: p.returncode() for p in self.peers}

    def log_tail(self, index: int, lines: int = 5) -> str:
        """The last ``lines`` lines peer ``index`` wrote (kept in memory: no disk needed)."""
        return " | ".join(self.logs.tail(index)[-lines:])

    def error_line(self, index: int) -> str:
        """The exited peer ``index``'s own error line (``peer i: error: …``), else its last non-Zenoh
        lines, once its output is read to the end (up to LAST_WORDS_S: what it left running may hold the pipe)."""
        self.logs.wait_end(index, LAST_WORDS_S)
        return error_line(self.logs.tail(index), index)

    def close_logs(self) -> dict[int, dict]:
        """Finish reading the (exited) peers' output; {index: problem} of the logs not written whole."""
        self.logs.close()
        return self.logs.problems()


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


_INTERRUPTS_HELD = 0
_INTERRUPT_PENDING = False


def interrupt_handler(signum, frame):
    """The handler :func:`install_signal_handlers` installs: KeyboardInterrupt, unless inside
    :func:`ignore_interrupts` (then remembered). Also a sweep's lockstep worker's (orchestrator.engine.executors)."""
    global _INTERRUPT_PENDING
    if _INTERRUPTS_HELD:  # inside the clean-up: remember it, do not cut it short
        _INTERRUPT_PENDING = True
        return
    raise KeyboardInterrupt


def take_held_interrupt() -> bool:
    """Whether a signal came while interrupts were held (:class:`ignore_interrupts`), and forget it:
    the clean-up it did not cut short still owes the caller the interrupt."""
    global _INTERRUPT_PENDING
    held, _INTERRUPT_PENDING = _INTERRUPT_PENDING, False
    return held


def install_signal_handlers() -> None:
    """SIGINT / SIGTERM / SIGHUP to the orchestrator: KeyboardInterrupt, so the run's
    ``finally`` blocks stop and kill the peers and write what was collected; during that
    clean-up (:func:`ignore_interrupts`) further signals are held, not raised."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, interrupt_handler)
        except (ValueError, OSError):  # not the main thread
            pass


class ignore_interrupts:
    """Context manager: signals handled by :func:`install_signal_handlers` do not raise inside."""

    def __enter__(self):
        global _INTERRUPTS_HELD
        _INTERRUPTS_HELD += 1
        return self

    def __exit__(self, *exc):
        global _INTERRUPTS_HELD
        _INTERRUPTS_HELD -= 1
        return False
