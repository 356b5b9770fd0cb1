"""A nemesis campaign: random runs under random schedules of faults, checked against the invariants.

    python benchmarks/bench_nemesis.py --seeds 200 [--first 0] [--json FILE] [--keep DIR]
    python benchmarks/bench_nemesis.py --only 17,42          # replay given seeds (a violation's)
    python benchmarks/bench_nemesis.py --tables FILE.json    # docs/faults.md's tables of a campaign

Seed s fixes everything of its trial (random.Random(s)): the clock (lockstep or realtime), N
(2–6 users), the scheme (traditional, averaged, wave, centralized), where the peers run (local
processes, or one network namespace each when run as root with ``ip``: tests/_netlab.py), the
security mode (tls in namespaces; tls or usrpwd locally), a network (delay, loss) and up to 3
faults at random moments of the run, drawn from:

* ``peer_kill`` (SIGKILL), ``peer_stop`` (SIGSTOP, SIGCONT after a hold) of a random peer;
* ``orchestrator_stop`` (SIGSTOP + SIGCONT), ``orchestrator_kill`` (SIGKILL), ``interrupt`` (SIGINT);
* ``partition``: a namespace's link down, up after the hold (a real partition; namespaces only);
* ``slow_link``: a namespace's link made slow and lossy (tc netem 20–60 ms, 2–10 %) for the hold;
* ``forger``: a session holding peer h's valid certificate (tls) or the run's pair (usrpwd) that
  publishes states ahead of the run as another peer, a ctl/stop and a ctl/gone;
* ``full_disk``: ``--out`` on a 1 MiB tmpfs, filled up at the fault's moment (root only).

Each trial is ``orchestrator run … --json`` in a session of its own. Checked, per seed:

The Zenoh link lease is the run's 30 s, or 3 s for a third of the seeds, so that a pause or a
partition outlasts it now and then (the links are lost; the peers go on without the
orchestrator, and hold the rows they publish for it).

* ``exit``: the exit status is honest. 0 only if the written trace has every planned step of
  every peer and equals the model: the reference (lockstep) or the replay of what the peers
  used (realtime), recomputed here from trace.npz. Otherwise a documented status
  (orchestrator/exit_status.py) with the cause named in ``error``; a SIGKILLed orchestrator's
  −9, an interrupted one's 130. A run whose faults are all ridden out by design (an orchestrator
  paused for up to 8 s, but not from the peers' start-up past their connect timeout; a peer
  paused or a partition shorter than the link lease; a slow link; a forger refused by TLS)
  must end 0;
* ``lost``: every row a surviving peer recorded is in the trace (its rows 0 … steps are
  finite), or the summary names that peer among its problems or in its error;
* ``left``: no process of the run outlives the command (by its run id, its peers' pids, inside
  the namespaces), no secret file (``credentials``, ``identity/``) or row spool is left, and
  nothing in the command's own temporary directory (its TMPDIR, one per trial) but what a full
  disk made it save there instead;
* ``hang``: the command ends within 60 s + 3 × the duration + the faults' holds.

Output: per seed a line; at the end seeds, faults injected by kind, outcomes by exit status,
violations by invariant (the goal: none) and the wall time; ``--json`` writes all of it.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import psutil

from haptic_coop.network.transport import LEASE_MS, open_session
from haptic_coop.network.wire import control as proto
from haptic_coop.network.wire import keys
from haptic_coop.network.wire.codec import encode_state
from haptic_coop.orchestrator.analysis.preflight import preflight
from haptic_coop.orchestrator.analysis.reference import Trace, simulate
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.orchestrator.engine.run import CONNECT_PER_PEER_S, CONNECT_TIMEOUT_S
from haptic_coop.orchestrator.exit_status import ExitStatus
from haptic_coop.orchestrator.report.traces import read_npz
from haptic_coop.peer.model.params import n_steps as config_steps

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "scaling.yaml"
sys.path.insert(0, str(ROOT / "tests"))  # tests/_netlab.py: the namespace lab

SCHEMES = ("traditional", "averaged", "wave", "centralized")
FAULTS = (
    "peer_kill",
    "peer_stop",
    "orchestrator_stop",
    "orchestrator_kill",
    "interrupt",
    "partition",
    "slow_link",
    "forger",
    "full_disk",
)
NETNS_ONLY = ("partition", "slow_link")
ROOT_ONLY = ("full_disk",)
INVARIANTS = ("exit", "lost", "left", "hang")
STALL_S = 20.0  # orchestrator.engine.run.STALL_S: a pause shorter than this (and the lease) is ridden out
RIDDEN_OUT_S = 8.0  # the longest hold drawn for a pause or a partition that must be ridden out
ANNOUNCE = re.compile(r"run (\S+): orchestrator on (.+); credentials (.+)")


@dataclass
class Fault:
    kind: str
    at_s: float  # after the peers run [s]
    hold_s: float = 0.0  # a pause's, a partition's, a slow link's length [s]
    target: int | None = None  # the peer (or namespace) it hits


@dataclass
class Trial:
    seed: int
    clock: str
    n: int
    scheme: str
    netns: bool
    security: str
    duration_s: float
    delay_ms: float
    loss: float
    faults: list[Fault] = field(default_factory=list)
    lease_ms: int | None = None  # the Zenoh link lease, if not the run's default (30 s)

    def overrides(self) -> list[str]:
        return [
            f"users={{count: {self.n}}}",
            f"clock={self.clock}",
            f"scheme={self.scheme}",
            f"duration_s={self.duration_s}",
            f"network.delay_ms={self.delay_ms}",
            f"network.loss={self.loss}",
            f"network.seed={self.seed}",
            f"security.mode={self.security}",
            *([f'zenoh.options={{"transport.link.tx.lease": {self.lease_ms}}}'] if self.lease_ms else []),
        ]

    def benign(self) -> bool:
        """Whether every fault is one the run rides out by design (its result must then be exit 0)."""
        ok = {"peer_stop", "orchestrator_stop", "partition", "slow_link"}
        if self.security == "tls":
            ok.add("forger")
        lease_s = (self.lease_ms or LEASE_MS) / 1000
        # a peer paused or cut off past the lease has lost its links: it is rightly taken for dead
        # (the orchestrator, its peers wait for: ORCHESTRATOR_WAIT_S)
        limit = {"peer_stop": lease_s - 0.5, "partition": lease_s - 0.5}
        return all(
            f.kind in ok
            and f.hold_s < min(STALL_S, RIDDEN_OUT_S, limit.get(f.kind, STALL_S)) + 0.5
            and not self.outlasts_the_connect(f)
            for f in self.faults
        )

    def outlasts_the_connect(self, f: Fault) -> bool:
        """An orchestrator paused from the peers' start-up past their connect timeout: each peer gives
        up ("cannot reach the orchestrator", exit 1 naming it: the documented answer, not a run to
        ride out). The campaign's seed 121, 0.63 s + 6.83 s against 6.25 s; counted from the peers'
        launch (the fault clock's zero), so a pause that began once they were in is counted too."""
        nodes = self.n + (1 if self.scheme == "centralized" else 0)
        connect_s = CONNECT_TIMEOUT_S + CONNECT_PER_PEER_S * nodes
        return f.kind == "orchestrator_stop" and f.at_s < connect_s <= f.at_s + f.hold_s + 0.5


def draw(seed: int, *, netns_ok: bool, root: bool) -> Trial:
    """Trial ``seed``: everything drawn from random.Random(seed) (the same on every machine of the same kind)."""
    rnd = random.Random(seed)
    clock = rnd.choice(("lockstep", "realtime"))
    netns = netns_ok and rnd.random() < 0.3
    trial = Trial(
        seed=seed,
        clock=clock,
        n=rnd.randint(2, 6 if clock == "lockstep" else 4),
        scheme=rnd.choice(SCHEMES),
        netns=netns,
        security="tls" if netns or rnd.random() < 0.5 else "usrpwd",
        duration_s=round(rnd.uniform(6.0, 12.0) if clock == "lockstep" else rnd.uniform(3.0, 5.0), 1),
        delay_ms=float(rnd.choice((1, 2, 3, 5))),
        loss=float(rnd.choice((0, 0, 1, 5, 13))),
    )
    while not _stable(trial):  # a config the run refuses (exit 2, nothing started) tests nothing here
        trial.delay_ms, trial.scheme = 1.0, "averaged"
    kinds = [k for k in FAULTS if (netns or k not in NETNS_ONLY) and (root or k not in ROOT_ONLY)]
    span = 1.5 if clock == "lockstep" else trial.duration_s  # a lockstep run's wall time is short
    for _ in range(rnd.choice((0, 1, 1, 2, 2, 3))):
        kind = rnd.choice(kinds)
        hold = round(rnd.uniform(0.3, RIDDEN_OUT_S), 2) if kind in ("peer_stop", "orchestrator_stop") else 0.0
        hold = round(rnd.uniform(0.5, 5.0), 2) if kind in NETNS_ONLY else hold
        trial.faults.append(Fault(kind, round(rnd.uniform(0.0, span), 2), hold, rnd.randrange(trial.n)))
    if sum(f.kind == "full_disk" for f in trial.faults) > 1:  # one disk to fill
        first = _first(trial, "full_disk")
        trial.faults = [f for i, f in enumerate(trial.faults) if f.kind != "full_disk" or i == first]
    trial.lease_ms = rnd.choice((None, None, 3000))  # drawn last: the rest of a seed's trial is as before
    return trial


def _stable(trial: Trial) -> bool:
    return preflight(resolved(load(str(CONFIG), trial.overrides()))).stable is not False


def _first(trial: Trial, kind: str) -> int:
    return next(i for i, f in enumerate(trial.faults) if f.kind == kind)


# ---------------------------------------------------------------- the trial's processes


class Command:
    """``orchestrator run`` of a trial, in a session of its own; its stderr read as it comes."""

    def __init__(self, trial: Trial, out: Path, hosts: list[dict] | None, cfg_path: Path, tmp: Path):
        argv = [sys.executable, "-m", "haptic_coop.orchestrator", "run", str(cfg_path), "--out", str(out)]
        argv += ["--json", "--no-plots", "--no-live"]
        for o in trial.overrides():
            argv += ["--set", o]
        if hosts is not None:
            argv += ["--set", "hosts=" + json.dumps(hosts)]
        self.tmp = tmp  # the command's own temporary directory: what it leaves there is its own
        env = {**os.environ, "TMPDIR": str(tmp)}
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, cwd=ROOT, env=env
        )
        self.stderr: list[str] = []
        self.stdout = ""
        self.announced = threading.Event()
        self.run_id = ""
        self.endpoints: list[str] = []
        self.seen_pids: set[int] = set()
        threading.Thread(target=self._read_stderr, daemon=True).start()
        threading.Thread(target=self._read_stdout, daemon=True).start()

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)
            m = ANNOUNCE.fullmatch(line.strip())
            if m and not self.announced.is_set():
                self.run_id, self.endpoints = m.group(1), m.group(2).split(", ")
                self.announced.set()

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        self.stdout = self.proc.stdout.read()

    def peers(self) -> dict[int, psutil.Process]:
        """The run's peer processes now, by index."""
        out = {}
        try:
            kids = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.Error:
            return out
        for p in kids:
            try:
                argv = p.cmdline()
            except psutil.Error:
                continue
            if "haptic_coop.peer" in argv and "--index" in argv:
                out[int(argv[argv.index("--index") + 1])] = p
                self.seen_pids.add(p.pid)
                if not self.run_id:  # --json keeps the command's header line to itself: the peers name both
                    self.run_id = argv[argv.index("--run-id") + 1]
                    self.endpoints = [argv[k + 1] for k, a in enumerate(argv) if a == "--connect"]
        return out

    def wait_running(self, n: int, timeout_s: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            if len(self.peers()) >= n:
                return True
            time.sleep(0.02)
        return False


def _signal(proc: psutil.Process | subprocess.Popen, sig: int) -> None:
    try:
        proc.send_signal(sig)
    except (ProcessLookupError, psutil.Error):
        pass


class Nemesis:
    """Applies a trial's faults on their timeline (a thread each), and undoes what must be undone."""

    def __init__(self, trial: Trial, cmd: Command, lab, out: Path, disk: Path | None, n_nodes: int):
        self.trial, self.cmd, self.lab, self.out, self.disk, self.n_nodes = trial, cmd, lab, out, disk, n_nodes
        self.done: list[dict] = []
        self.undo: list = []
        self.forged = 0
        self.forger_links = 0
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []

    def start(self) -> None:
        t0 = time.monotonic()
        for f in self.trial.faults:
            t = threading.Thread(target=self._apply, args=(f, t0), daemon=True)
            t.start()
            self.threads.append(t)

    def _apply(self, f: Fault, t0: float) -> None:
        if self.stop.wait(max(0.0, t0 + f.at_s - time.monotonic())) or self.cmd.proc.poll() is not None:
            return
        target = (f.target or 0) % self.n_nodes
        peer = self.cmd.peers().get(target)
        orch = self.cmd.proc
        record = {"kind": f.kind, "at_s": f.at_s, "hold_s": f.hold_s, "target": target}
        if f.kind == "peer_kill" and peer is not None:
            _signal(peer, signal.SIGKILL)
        elif f.kind in ("peer_stop", "orchestrator_stop"):
            victim = peer if f.kind == "peer_stop" else orch
            if victim is None:
                return
            _signal(victim, signal.SIGSTOP)
            self.undo.append(lambda v=victim: _signal(v, signal.SIGCONT))
            self.stop.wait(f.hold_s)
            _signal(victim, signal.SIGCONT)
        elif f.kind == "orchestrator_kill":
            _signal(orch, signal.SIGKILL)
        elif f.kind == "interrupt":
            _signal(orch, signal.SIGINT)
        elif f.kind in NETNS_ONLY:
            self._link(f, target)
        elif f.kind == "forger":
            self._forge(target)
        elif f.kind == "full_disk" and self.disk is not None:
            _fill(self.disk)
        else:
            return
        self.done.append(record)

    def _link(self, f: Fault, i: int) -> None:
        from _netlab import ip

        veth = self.lab.veths[i]
        if f.kind == "partition":
            ip("link", "set", veth, "down", check=False)
            self.undo.append(lambda: ip("link", "set", veth, "up", check=False))
            self.stop.wait(f.hold_s)
            ip("link", "set", veth, "up", check=False)
            return
        rnd = random.Random(self.trial.seed * 7919 + i)
        delay, loss = rnd.randint(20, 60), rnd.randint(2, 10)
        tc = ["tc", "qdisc", "add", "dev", veth, "root", "netem", "delay", f"{delay}ms", "loss", f"{loss}%"]
        subprocess.run(tc, capture_output=True, check=False)
        clear = ["tc", "qdisc", "del", "dev", veth, "root"]
        self.undo.append(lambda: subprocess.run(clear, capture_output=True, check=False))
        self.stop.wait(f.hold_s)
        subprocess.run(clear, capture_output=True, check=False)

    def _forge(self, holder: int) -> None:
        """A session with node ``holder``'s secret, speaking as another node and as the orchestrator."""
        secret = self.out / (f"identity/peer-{holder}.json" if self.trial.security == "tls" else "credentials")
        if not secret.exists():
            return
        victim = (holder + 1) % self.trial.n
        eps = list(self.cmd.endpoints) + _peer_endpoints(self.cmd, self.trial.security)
        try:
            sess = open_session({}, listen=[], connect=eps, credentials_file=str(secret))
        except Exception:  # noqa: BLE001 — the run may be over, its files gone
            return
        run_id, n_steps = self.cmd.run_id, int(self.trial.duration_s * 1000)
        deadline = time.monotonic() + 2.0
        while not list(sess.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.02)
        self.forger_links = len(list(sess.info.peers_zid()))  # it got in: what it says is refused, or used
        try:
            pub = sess.declare_publisher(keys.svo_state(run_id, victim))
            for k in range(0, n_steps + 1):
                pub.put(encode_state(run_id, victim, k, 0.5, 0.0, time.time_ns()))
                self.forged += 1
            for _ in range(5):
                sess.put(keys.control(run_id, "gone"), proto.gone_message(victim, 0))
                sess.put(keys.control(run_id, "stop"), proto.stop_message())
                self.forged += 2
                time.sleep(0.05)
        finally:
            sess.close()

    def finish(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=10)
        for u in self.undo:
            u()


def _peer_endpoints(cmd: Command, security: str) -> list[str]:
    proto_name = "tls" if security == "tls" else "tcp"
    eps = []
    for p in cmd.peers().values():
        try:
            for c in p.net_connections(kind="tcp"):
                if c.status == psutil.CONN_LISTEN:
                    eps.append(f"{proto_name}/{c.laddr.ip}:{c.laddr.port}")
        except psutil.Error:
            pass
    return eps


def _fill(disk: Path) -> None:
    """Fill the tmpfs under ``--out`` up to its last byte."""
    try:
        with open(disk / "filler", "wb") as f:
            while True:
                f.write(b"\0" * 65536)
    except OSError:
        pass


# ---------------------------------------------------------------- checks


def check_exit(
    trial: Trial, rc: int, summary: dict | None, run_dir: Path, cfg: dict, kinds: set[str], said: list[str]
) -> list[str]:
    """The ``exit`` invariant's violations (sentences); ``said``: the command's own lines on stderr."""
    documented = {int(s) for s in ExitStatus}
    if "orchestrator_kill" in kinds and rc == -signal.SIGKILL:
        return []
    if rc not in documented:
        return [f"exit status {rc} is not a documented one"]
    if summary is None:
        return [f"exit {rc} and no summary on stdout"]
    if rc != 0:
        named = summary.get("error") or summary.get("interrupted") or any(": error: " in line for line in said)
        out = [] if named else [f"exit {rc} with no cause named"]
        if trial.benign() and "interrupt" not in kinds:
            out.append(f"exit {rc} though every fault is ridden out by design: {summary.get('error')}")
        return out
    trace_file = trace_file_of(run_dir, said)
    if trace_file is None:
        return ["exit 0 without a trace.npz"]
    trace = Trace(**read_npz(trace_file))
    steps = config_steps(cfg)
    if trace.x_copy.shape[0] != steps + 1 or not np.isfinite(trace.x_copy).all():
        return [f"exit 0 but the trace has {trace.x_copy.shape[0]} rows of {steps + 1} or missing ones"]
    model = simulate(cfg) if trial.clock == "lockstep" else simulate(cfg, used_step=trace.used_step)
    if not np.array_equal(model.x_copy, trace.x_copy):
        what = "reference" if trial.clock == "lockstep" else "replay"
        return [f"exit 0 but the trace differs from the {what} by {np.nanmax(abs(model.x_copy - trace.x_copy)):.3g} m"]
    return []


SAVED_INSTEAD = re.compile(r"saved instead in (\S+): ([^;]*)")


def trace_file_of(run_dir: Path, said: list[str]) -> Path | None:
    """Where the run's trace.npz is: its folder, or where its error line says it was saved instead."""
    if (run_dir / "trace.npz").exists():
        return run_dir / "trace.npz"
    for line in said:
        m = SAVED_INSTEAD.search(line)
        if m and "trace.npz" in m.group(2) and (Path(m.group(1)) / "trace.npz").exists():
            return Path(m.group(1)) / "trace.npz"
    return None


def check_lost(summary: dict | None, run_dir: Path, said: list[str]) -> list[str]:
    """The ``lost`` invariant's violations: a surviving peer's recorded rows missing, unsaid."""
    if summary is None:
        return []
    named = json.dumps(summary.get("verdict", {}).get("problems", [])) + str(summary.get("error") or "")
    trace_file = trace_file_of(run_dir, said)
    if trace_file is None:
        ran = [p["index"] for p in summary.get("peers", []) if (p.get("steps") or 0) > 0]
        return [f"peers {ran} ran, and there is no trace.npz anywhere"] if ran else []
    x = read_npz(trace_file)["x_copy"]
    out = []
    for p in summary.get("peers", []):
        i, steps = p["index"], p.get("steps") or 0
        if p.get("failed") or p.get("outcome") not in ("done",):
            continue
        have = int(np.isfinite(x[: steps + 1, i]).sum())
        if have < min(steps + 1, x.shape[0]) and f"peer {i}" not in named and f'"peer": {i}' not in named:
            out.append(f"peer {i} recorded {steps} steps, the trace has {have} rows, and nothing says so")
    return out


def check_left(cmd: Command, out: Path, lab) -> list[str]:
    """The ``left`` invariant's violations: processes, secrets, spools, temporary folders."""
    deadline = time.monotonic() + 5.0
    while True:
        alive = [pid for pid in cmd.seen_pids if _alive(pid)]
        named = [p.pid for p in psutil.process_iter(["cmdline"]) if _names(p, cmd.run_id)]
        inside = lab.pids() if lab is not None else []
        if not (alive or named or inside) or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    found = [f"process {pid} outlived the command" for pid in sorted(set(alive) | set(named))]
    found += [f"process {pid} left in a namespace" for pid in inside]
    for p in out.rglob("*"):
        if p.name in ("credentials", "identity") or p.name.startswith("rows-"):
            found.append(f"{p} left behind")
    # its temporary directory (TMPDIR): nothing but what a full disk made it save there instead
    # (haptic-coop-<run id>, named in its error line: the trial's output, not a leftover)
    found += [f"{p} left behind" for p in sorted(cmd.tmp.iterdir()) if not p.name.startswith("haptic-coop-")]
    return found


def _names(p: psutil.Process, run_id: str) -> bool:
    return bool(run_id) and p.pid != os.getpid() and run_id in " ".join(p.info["cmdline"] or [])


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


# ---------------------------------------------------------------- one trial, the campaign


def bound_s(trial: Trial) -> float:
    """How long the command may take before it is a hang [s] (see the module's docstring)."""
    return 60.0 + 3.0 * trial.duration_s + sum(f.hold_s for f in trial.faults)


def run_trial(trial: Trial, work: Path) -> dict:
    """Long because it is one trial's outline: lab, disk, command, faults, wait, every check, clean-up."""
    from _netlab import Lab

    t_start = time.monotonic()
    n_nodes = trial.n + (1 if trial.scheme == "centralized" else 0)
    lab = Lab(n_nodes) if trial.netns else None
    disk: Path | None = None
    kinds = {f.kind for f in trial.faults}
    out_parent = work / f"seed-{trial.seed}"
    shutil.rmtree(out_parent, ignore_errors=True)  # an earlier campaign's, in the same --keep
    out_parent.mkdir(parents=True)
    record: dict = {"trial": asdict(trial), "violations": {}}
    try:
        if lab is not None:
            lab.up()
        if "full_disk" in kinds:
            disk = out_parent / "disk"
            disk.mkdir()
            subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], check=True)
        out = (disk or out_parent) / "run"
        cfg_path = CONFIG
        tmp = out_parent / "tmp"
        tmp.mkdir()
        cmd = Command(trial, out, lab.hosts() if lab is not None else None, cfg_path, tmp)
        nemesis = Nemesis(trial, cmd, lab, out, disk, n_nodes)
        if cmd.wait_running(n_nodes):
            nemesis.start()
        hang = False
        try:
            cmd.proc.wait(timeout=bound_s(trial))
        except subprocess.TimeoutExpired:
            hang = True
            os.killpg(cmd.proc.pid, signal.SIGKILL)
            cmd.proc.wait()
        nemesis.finish()
        time.sleep(0.2)  # the stdout reader's last bytes
        rc = cmd.proc.returncode
        summary = _summary(cmd.stdout)
        cfg = resolved(load(str(cfg_path), trial.overrides()))
        record.update(
            exit=rc,
            error=(summary or {}).get("error"),
            said=[line.strip() for line in cmd.stderr if line.startswith("orchestrator")][-4:],
            faults_done=nemesis.done,
            forged=nemesis.forged,
            forger_links=nemesis.forger_links,
            wall_s=round(time.monotonic() - t_start, 2),
        )
        v = record["violations"]
        v["hang"] = [f"not ended within {bound_s(trial):.0f} s"] if hang else []
        said = [line.strip() for line in cmd.stderr]
        v["exit"] = check_exit(trial, rc, summary, out, cfg, {f["kind"] for f in nemesis.done}, said)
        v["lost"] = check_lost(summary, out, said)
        v["left"] = check_left(cmd, out_parent, lab)
    finally:
        if disk is not None:
            subprocess.run(["umount", "-l", str(disk)], capture_output=True, check=False)
        if lab is not None:
            lab.down()
    for line in record.get("said", []):  # what a full disk made the command save elsewhere: this trial's
        m = SAVED_INSTEAD.search(line)
        if m and Path(m.group(1)).name.startswith("haptic-coop-"):
            shutil.rmtree(m.group(1), ignore_errors=True)
    record["violations"] = {k: x for k, x in record["violations"].items() if x}
    return record


def _summary(stdout: str) -> dict | None:
    try:
        return json.loads(stdout)
    except ValueError:
        return None


def campaign(seeds: list[int], work: Path, *, echo=print) -> dict:
    """Every seed's trial; the report's numbers (see the module's docstring)."""
    from _netlab import unavailable

    netns_ok = unavailable() is None
    root = os.geteuid() == 0
    t0 = time.monotonic()
    records = []
    for seed in seeds:
        trial = draw(seed, netns_ok=netns_ok, root=root)
        rec = run_trial(trial, work)
        records.append(rec)
        where = "netns" if trial.netns else "local"
        faults = ",".join(f"{f['kind']}@{f['at_s']}" for f in rec["faults_done"]) or "none"
        bad = "; ".join(f"{k}: {x}" for k, xs in rec["violations"].items() for x in xs) or "ok"
        lease = (trial.lease_ms or LEASE_MS) / 1000
        echo(
            f"seed {seed:4d} {trial.clock:8s} N={trial.n} {trial.scheme:11s} {where} {trial.security:6s} "
            f"lease {lease:g} s faults {faults} -> exit {rec['exit']} ({rec['wall_s']} s): {bad}"
        )
    return report(records, time.monotonic() - t0)


def report(records: list[dict], wall_s: float) -> dict:
    faults = Counter(f["kind"] for r in records for f in r["faults_done"])
    exits = Counter(str(r["exit"]) for r in records)
    violations = Counter(k for r in records for k in r["violations"])
    return {
        "seeds": len(records),
        "faults_injected": {k: faults.get(k, 0) for k in FAULTS},
        "exits": dict(sorted(exits.items())),
        "violations": {k: violations.get(k, 0) for k in INVARIANTS},
        "violating_seeds": [r["trial"]["seed"] for r in records if r["violations"]],
        "wall_s": round(wall_s, 1),
        "records": records,
    }


def code_version() -> str | None:
    """The commit the campaign runs (``<sha>-dirty`` with uncommitted changes); None outside git."""

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()

    try:
        return git("rev-parse", "HEAD") + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def markdown(res: dict) -> str:
    """The report as docs/faults.md's tables: faults by kind against the runs' exit statuses, and
    the violations by invariant."""
    names = {int(x): x.name for x in ExitStatus} | {-signal.SIGKILL: "KILLED"}
    exits = sorted({int(r["exit"]) for r in res["records"]})
    head = "| fault (runs with it) | injected | " + " | ".join(f"{names.get(e, e)} ({e})" for e in exits) + " |"
    lines = [head, "| --- " * (2 + len(exits)) + "|"]
    for kind in ("none", *FAULTS):
        runs = [
            r
            for r in res["records"]
            if kind in {f["kind"] for f in r["faults_done"]} or (kind == "none" and not r["faults_done"])
        ]
        if not runs:
            continue
        count = Counter(int(r["exit"]) for r in runs)
        done = len(runs) if kind == "none" else res["faults_injected"][kind]
        lines.append(f"| {kind} | {done} | " + " | ".join(str(count.get(e, 0)) for e in exits) + " |")
    lines += ["", "| invariant | violations |", "| --- | --- |"]
    lines += [f"| {k} | {v} |" for k, v in res["violations"].items()]
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--only", help="comma-separated seeds to run instead")
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--keep", metavar="DIR", help="keep every trial's --out here (default: a temporary folder)")
    p.add_argument("--markdown", action="store_true", help="also print the tables of docs/faults.md")
    p.add_argument("--tables", metavar="JSON", help="only print the tables of an earlier campaign's --json")
    a = p.parse_args()
    if a.tables:
        print(markdown(json.loads(Path(a.tables).read_text())))
        return 0
    seeds = [int(s) for s in a.only.split(",")] if a.only else list(range(a.first, a.first + a.seeds))
    code = code_version()
    with tempfile.TemporaryDirectory(prefix="nemesis-") as tmp:
        res = campaign(seeds, Path(a.keep or tmp), echo=lambda line: print(line, flush=True))
    res = {"code": code, "command": " ".join(["benchmarks/bench_nemesis.py", *sys.argv[1:]]), **res}
    brief = {k: v for k, v in res.items() if k != "records"}
    print(json.dumps(brief, indent=1))
    if a.markdown:
        print(markdown(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 1 if res["violating_seeds"] else 0


if __name__ == "__main__":
    sys.exit(main())
