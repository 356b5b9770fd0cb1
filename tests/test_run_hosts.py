"""Runs whose peers sit on other hosts: one network namespace per peer (tests/_netlab.py), joined
by a bridge, addresses from 10.200.<k>.0/24; the ssh launcher against a real sshd in a namespace.

* lockstep, 3 users, each peer in its own namespace, equals the reference bit for bit, in
  the peer topology (the peers mesh: TCP between the peers' own addresses) and in the
  client topology (each peer's only connection is to the orchestrator's router);
* nothing listens beyond the addresses the config names;
* a centralized run's server on a host of its own, as the hosts section's last entry;
* a realtime run completes, its health reported;
* one namespace's link taken down mid-run is a dead peer: exit 3, the survivors finish,
  nothing left in any namespace;
* over ssh: the same equality; the ssh client killed mid-run, or the orchestrator SIGKILLed,
  leaves no process on the "remote host";
* the lab itself is always removed, also after a failure, and stale labs are found.

Skipped where namespaces cannot be made (not root, no `ip`) or no sshd is installed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from _netlab import Lab, Sshd, netns_pids, remove_stale, sockets, sshd_unavailable, unavailable
from _runhelp import CONFIGS, assert_no_peer_left, config, wait_running, when_step

import haptic_coop.orchestrator.engine.run as run_mod
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.engine.run import execute
from haptic_coop.orchestrator.exit_status import ExitStatus

pytestmark = pytest.mark.processes

ROOT = os.path.dirname(CONFIGS)
# A cut-off host is noticed after Zenoh's lease (default 10 s) and a BLOCK put towards it gives
# up after wait_before_close (default 5 s): both shortened, for every process of the run, to the
# 3 s docs/distributed.md recommends (1 s also expired healthy links on a loaded machine).
FAST_FAILURE = {
    "transport.link.tx.lease": 3000,  # ms
    "transport.link.tx.queue.congestion_control.block.wait_before_close": 3_000_000,  # µs
}


def _cfg(hosts: list[dict], *overrides: str) -> dict:
    return config("three_users_avg.yaml", "clock=lockstep", "duration_s=1.0", "hosts=" + json.dumps(hosts), *overrides)


def _tcp(pid: int) -> list:
    return [s for s in sockets(pid) if s.proto.startswith("tcp")]


def _snapshot(group, out: dict) -> None:
    """Every launched process's sockets and the orchestrator's listening ones, while the run runs."""
    for p in group.peers:
        out[p.index] = sockets(p.pid)
    out["orchestrator"] = [s for s in sockets(os.getpid()) if s.state in ("LISTEN", "UDP")]


@pytest.mark.parametrize("topology, scheme", [("peer", "averaged"), ("client", "averaged"), ("peer", "wave")])
def test_lockstep_one_peer_per_namespace_equals_the_reference(netlab, topology, scheme):
    lab = netlab(3)
    cfg = _cfg(lab.hosts(), f"zenoh.mode={topology}", f"scheme={scheme}")
    seen: dict = {}
    res = execute(cfg, on_started=lambda group, plane: _snapshot(group, seen))
    s = res.summary
    assert s["exit_status"] == 0 and s["error"] is None, s["error"]
    assert s["steps"] == 1000 and s["reference_max_error_m"] == 0.0
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert lab.pids() == [], "a process was left in a namespace"
    assert_no_peer_left(s)
    # Hosts beyond the loopback: every process its own certificate, every link mutual TLS
    assert cfg["security"]["mode"] == "tls" and all(ep.startswith("tls/") for ep in s["orchestrator_endpoints"])
    # Nothing listens beyond what the config names: the orchestrator on the bridge only
    # (derived: this machine's address towards the namespaces), each peer on its own address.
    assert {s.local[0] for s in seen["orchestrator"]} == {lab.gateway}, seen["orchestrator"]
    for i in range(3):
        listening = {s.local for s in seen[i] if s.state in ("LISTEN", "UDP")}
        remotes = {s.remote[0] for s in seen[i] if s.state == "ESTABLISHED"}
        if topology == "peer":
            assert listening and {a for a, _ in listening} == {lab.addresses[i]}, listening
            # gossip told every peer the others' locators: state messages go peer to peer
            others = set(lab.addresses) - {lab.addresses[i]}
            assert others <= remotes, (i, remotes)
        else:
            assert not listening, listening  # a Zenoh client listens nowhere
            assert remotes == {lab.gateway}, (i, remotes)  # everything, the states too, via the router


def test_a_server_on_a_host_of_its_own_equals_the_reference(netlab):
    """centralized: the server is one more process, placed by the hosts section like any peer (the
    last entry); its users hear it alone."""
    lab = netlab(4)
    s = (res := execute(_cfg(lab.hosts(), "scheme=centralized", "network.delay_ms=3"))).summary
    assert s["exit_status"] == 0 and s["error"] is None, s["error"]
    assert s["servers"] == [3] and s["reference_max_error_m"] == 0.0 and s["delta_final_m"] == 0.0
    cfg = _cfg(lab.hosts(), "scheme=centralized", "network.delay_ms=3")
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert lab.pids() == [], "a process was left in a namespace"
    assert_no_peer_left(s)


def test_realtime_one_peer_per_namespace_completes_with_its_health(netlab):
    lab = netlab(3)
    cfg = _cfg(lab.hosts(), "clock=realtime")
    s = execute(cfg).summary
    assert s["exit_status"] == 0 and s["error"] is None, s["error"]
    assert s["steps"] == 1000 and all(p["steps"] == 1000 for p in s["peers"])
    assert 0.0 <= s["deadline_miss_rate"] <= 1.0
    for p in s["peers"]:
        assert p["deadline_misses"] is not None and 0 <= p["deadline_misses"] <= 1000
        assert 0.0 <= p["lateness_us_p50"] <= p["lateness_us_p99"] <= p["lateness_us_max"]
    assert s["replay_max_error_m"] == 0.0  # the peers' arithmetic is exact whatever arrived late
    assert lab.pids() == []


def test_a_namespace_that_cannot_be_entered_is_named(netlab, tmp_path):
    lab = netlab(3)
    hosts = lab.hosts()
    hosts[0]["netns"] = f"{lab.names[0]}-missing"
    s = execute(_cfg(hosts), log_dir=tmp_path).summary
    assert s["exit_status"] == ExitStatus.RUN_FAILED == 1
    assert s["error"].startswith(
        f"peer 0 did not start (network namespace {hosts[0]['netns']}): status 255: ip netns exec"
    ), s["error"]
    assert "Cannot open network namespace" in s["error"]  # ip's own words, from the peer's log
    assert lab.pids() == []


def test_a_namespace_cut_off_mid_run_is_a_dead_peer(netlab, monkeypatch):
    # its token is gone once the lease runs out; that it stays away 5 s more is the default's business
    monkeypatch.setattr(run_mod, "TOKEN_GRACE_S", 1.0)
    lab = netlab(3)
    victim = 1
    # 12 000 steps: at ~5 000 lockstep steps/s a cut placed at step 300 lands mid-run on a loaded machine
    # too (with 4 000 it once landed after the last step); the survivors stall until the lease, then finish
    cfg = _cfg(lab.hosts(), "duration_s=12.0", "zenoh.options=" + json.dumps(FAST_FAILURE))
    res = execute(cfg, on_started=lambda group, plane: when_step(plane, victim, 300, lambda: lab.link_down(victim)))
    s = res.summary
    assert s["exit_status"] == ExitStatus.PEER_FAILED == 3, s["error"]
    assert s["failed_peers"] == [victim]
    assert f"peer {victim} failed at step" in s["error"]
    for p in s["peers"]:
        if p["index"] == victim:
            assert p["failed"] and 300 <= p["last_step"] < 12_000
        else:
            assert p["steps"] == 12_000 and not p.get("failed")
    assert s["replay_max_error_m"] == 0.0  # the survivors used exactly what the trace says
    assert lab.pids() == [], "a process was left in a namespace"
    assert_no_peer_left(s)


# ---------------------------------------------------------------- ssh


@pytest.fixture
def ssh_lab(netlab, tmp_path):
    """(lab of 3, sshd in namespace 2): users 0 and 1 via netns, user 2 over ssh to namespace 2."""
    reason = sshd_unavailable()
    if reason:
        pytest.skip(reason)
    lab = netlab(3)
    with Sshd(lab, 2, str(tmp_path)) as sshd:
        hosts = lab.hosts([0, 1]) + [
            {
                "launch": "ssh",
                "address": sshd.address,
                "python": sys.executable,  # the interpreter "installed there" (the same machine)
                "ssh": {"destination": f"root@{sshd.address}", "options": sshd.options},
            }
        ]
        yield lab, sshd, hosts


def _remote_left(sshd: Sshd, timeout_s: float = 3.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while sshd.session_pids() and time.monotonic() < deadline:
        time.sleep(0.05)
    return sshd.session_pids()


def test_ssh_peer_lockstep_equals_the_reference(ssh_lab):
    lab, sshd, hosts = ssh_lab
    cfg = _cfg(hosts)
    remote: list[int] = []
    res = execute(cfg, on_started=lambda group, plane: remote.extend(sshd.session_pids()))
    s = res.summary
    assert s["exit_status"] == 0 and s["error"] is None, s["error"]
    assert s["reference_max_error_m"] == 0.0
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert s["peers"][2]["pid"] in remote  # the peer reported its own pid: the one sshd started
    assert sshd.session_pids() == []  # the remote peer, its tether and the ssh session: gone on return
    assert lab.pids(0) == lab.pids(1) == []


def test_ssh_client_killed_mid_run_ends_the_remote_peer(ssh_lab):
    lab, sshd, hosts = ssh_lab
    cfg = _cfg(hosts, "duration_s=4.0", "zenoh.mode=client")
    info: dict = {}

    def on_started(group, plane):
        info["remote"] = sshd.session_pids()
        when_step(plane, 2, 300, lambda: os.kill(group.peers[2].pid, signal.SIGKILL))

    s = execute(cfg, on_started=on_started).summary
    assert s["exit_status"] == 3 and s["failed_peers"] == [2], s["error"]
    assert "the ssh client to root@" in s["peers"][2]["exit_how"] and "SIGKILL" in s["peers"][2]["exit_how"]
    assert [p["steps"] for p in s["peers"][:2]] == [4000, 4000]
    assert info["remote"] and _remote_left(sshd) == []  # the tether saw the session end and ended the peer
    assert lab.pids(0) == lab.pids(1) == []


def test_orchestrator_killed_leaves_nothing_in_any_namespace(ssh_lab, tmp_path):
    lab, sshd, hosts = ssh_lab
    raw = yaml.safe_load(open(os.path.join(CONFIGS, "three_users_avg.yaml")))
    raw.update(clock="lockstep", duration_s=60.0, hosts=hosts)
    path = tmp_path / "hosts.yaml"
    path.write_text(yaml.safe_dump(raw))
    out = tmp_path / "run"
    orch = subprocess.Popen(
        [sys.executable, "-m", "haptic_coop.orchestrator", "run", str(path), "--out", str(out), "--no-plots", "--json"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        cwd=ROOT,
    )
    try:
        wait_running(orch, out, 3)
        running = lab.pids(0) + lab.pids(1) + sshd.session_pids()
        assert len(running) >= 3
        orch.kill()  # SIGKILL: no clean-up of its own
        orch.wait(10)
    finally:
        if orch.poll() is None:
            orch.kill()
            orch.wait(10)
    # netns peers: PR_SET_PDEATHSIG; the ssh peer: its ssh client lost its stdin, the tether ended it
    deadline = time.monotonic() + 10
    while (lab.pids(0) or lab.pids(1) or sshd.session_pids()) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = {"netns 0": lab.pids(0), "netns 1": lab.pids(1), "sshd's namespace": sshd.session_pids()}
    assert not any(left.values()), {where: [_cmdline(p) for p in pids] for where, pids in left.items() if pids}


def _cmdline(pid: int) -> str:
    """A process as ``pid: command line`` (for a failure message)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f"{pid}: " + f.read().replace(b"\0", b" ").decode(errors="replace")[:200]
    except OSError:
        return f"{pid}: (gone)"


# ---------------------------------------------------------------- the lab itself


def test_the_lab_is_removed_after_a_failure_and_stale_labs_are_found():
    reason = unavailable()
    if reason:
        pytest.skip(reason)
    lab = Lab(2)
    with pytest.raises(RuntimeError, match="the test failed"):
        with lab:
            sleeper = subprocess.Popen(lab.exec_argv(1, ["sleep", "60"]))
            assert netns_pids(lab.names[1]) == [sleeper.pid]
            raise RuntimeError("the test failed")
    assert lab.existing() == []
    assert sleeper.wait(5) == -signal.SIGKILL
    # a lab whose creator died: found by its name and removed
    dead = next(p for p in range(4_000_000, 1, -1) if not os.path.exists(f"/proc/{p}"))
    stale = f"hcl-{dead:x}_0-0", f"hcb{dead:x}_0"
    subprocess.run(["ip", "netns", "add", stale[0]], check=True)
    subprocess.run(["ip", "link", "add", stale[1], "type", "bridge"], check=True)
    try:
        assert set(stale) <= set(remove_stale())
    finally:
        subprocess.run(["ip", "netns", "del", stale[0]], capture_output=True)
        subprocess.run(["ip", "link", "del", stale[1]], capture_output=True)
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert stale[0] not in listed
