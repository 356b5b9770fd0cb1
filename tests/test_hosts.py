"""The `hosts` section, the endpoints derived from it, the launchers' commands and the ssh tether,
without peer processes (those are in test_run_hosts.py)."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time

import psutil
import pytest
from _runhelp import config

from haptic_coop.network.transport import session_config
from haptic_coop.network.wire.topology import TOPOLOGIES, session_mode
from haptic_coop.orchestrator.config import ConfigError
from haptic_coop.orchestrator.config.hosts import LAUNCHES
from haptic_coop.orchestrator.engine.endpoints import plan, reachable, route_source, split_endpoint
from haptic_coop.orchestrator.engine.launch import (
    LAUNCHERS,
    SSH_DEFAULT_OPTIONS,
    Launcher,
    NetnsLauncher,
    PeerGroup,
    PeerPlan,
    SshLauncher,
    launcher_for,
)

NETNS = [{"launch": "netns", "netns": f"lab{i}", "address": f"10.200.9.{11 + i}"} for i in range(3)]


def _hosts(hosts) -> str:
    return "hosts=" + json.dumps(hosts)


# ---------------------------------------------------------------- the config section


@pytest.mark.parametrize(
    "overrides, error",
    [
        ([_hosts(NETNS[:2])], "hosts: one entry per user (3 users), got 2"),
        ([_hosts([{"launch": "netns", "address": "10.200.9.11"}, {}, {}])], "hosts[0]: netns: required"),
        ([_hosts([{"launch": "ssh", "address": "10.200.9.11"}, {}, {}])], "hosts[0]: ssh: required"),
        ([_hosts([{"netns": "lab0"}, {}, {}])], "hosts[0]: netns: required with launch: netns, and only there"),
        ([_hosts([{"launch": "netns", "netns": "lab0"}, {}, {}])], "hosts[0]: address: required with launch: netns"),
        ([_hosts([{"launch": "mars"}, {}, {}])], "hosts[0].launch: must be one of 'local', 'netns' or 'ssh'"),
        ([_hosts([{**NETNS[0], "address": "127.0.0.1"}, {}, {}])], "hosts[0]: address: must be an address the other"),
        ([_hosts([{**NETNS[0], "address": "0.0.0.0"}, {}, {}])], "hosts[0]: address: must be an address the other"),
        ([_hosts([{"address": "a b"}, {}, {}])], "hosts[0].address: must be an IP address or a host name"),
        ([_hosts([{"port": 70000}, {}, {}])], "hosts[0].port: must be <= 65535"),
        ([_hosts([{"port": True}, {}, {}])], "hosts[0].port: must be a number"),
        ([_hosts([{**NETNS[0], "netns": "a/b"}, {}, {}])], "hosts[0].netns: must be a network namespace name"),
        (
            [_hosts([{"launch": "ssh", "address": "10.0.0.3", "ssh": {"destination": "-oProxyCommand=x"}}, {}, {}])],
            "hosts[0].ssh.destination: must be [user@]host",
        ),
        (
            [_hosts([{"launch": "ssh", "address": "10.0.0.3", "ssh": {"destination": "pc3", "opts": []}}, {}, {}])],
            "hosts[0].ssh.opts: unknown key",
        ),
        # peer topology: the remote peers could never reach a peer on this machine's loopback
        ([_hosts([NETNS[0], {}, {}])], "hosts[1].address: peers on other hosts (hosts[0]) cannot reach"),
        (
            [_hosts(NETNS), "zenoh.listen=[tcp/127.0.0.1:7447]"],
            "zenoh.listen: hosts[0] (netns) cannot reach ['tcp/127.0.0.1:7447']",
        ),
        (["zenoh.mode=router"], "zenoh.mode: must be one of 'peer' or 'client', got 'router'"),
    ],
)
def test_bad_hosts_are_one_line_errors_naming_the_key(overrides, error):
    with pytest.raises(ConfigError) as err:
        config("three_users_avg.yaml", *overrides)
    assert str(err.value).startswith(error), str(err.value)
    assert "\n" not in str(err.value)


def test_hosts_resolve_with_defaults():
    cfg = config("three_users_avg.yaml")
    assert cfg["hosts"] is None
    ssh = {"launch": "ssh", "address": "pc3.lab", "ssh": {"destination": "me@pc3"}}
    cfg = config("three_users_avg.yaml", _hosts([NETNS[0], NETNS[1], ssh]))
    assert cfg["hosts"][2] == {
        "launch": "ssh",
        "address": "pc3.lab",
        "port": 0,
        "netns": None,
        "ssh": {"destination": "me@pc3", "options": []},
        "python": None,
    }
    local = config("three_users_avg.yaml", _hosts([{}, {"port": 7450}, {"address": "::1"}]))["hosts"]
    assert [h["address"] for h in local] == ["127.0.0.1", "127.0.0.1", "::1"]
    # a local peer among remote ones is fine in the client topology (it listens nowhere)
    assert config("three_users_avg.yaml", _hosts([NETNS[0], {}, {}]), "zenoh.mode=client")["hosts"][1]["launch"]


def test_every_launch_name_has_one_launcher():
    assert tuple(LAUNCHERS) == LAUNCHES
    for name in LAUNCHES:
        host = {"launch": name, "netns": "lab0", "ssh": {"destination": "pc3", "options": []}, "python": None}
        assert type(launcher_for(host)) is LAUNCHERS[name]


# ---------------------------------------------------------------- topologies and endpoints


def test_topology_gives_each_role_its_zenoh_mode():
    assert [session_mode(t, r) for t in TOPOLOGIES for r in ("site", "orchestrator")] == [
        "peer",
        "peer",
        "client",
        "router",
    ]
    client = session_config({"mode": "client"}, listen=["tcp/127.0.0.1:0"], connect=["tcp/127.0.0.1:7447"])
    assert json.loads(client.get_json("mode")) == "client"
    assert json.loads(client.get_json("listen/endpoints")) == []  # a Zenoh client given endpoints would open them
    router = session_config({"mode": "client"}, listen=["tcp/127.0.0.1:7447"], role="orchestrator")
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_local_runs_listen_on_the_loopback_only():
    for hosts in ([], [_hosts([{}, {}, {}])]):
        for mode in TOPOLOGIES:
            ep = plan(config("three_users_avg.yaml", f"zenoh.mode={mode}", *hosts))
            assert len(ep.orchestrator) == 1 and ep.orchestrator[0].startswith("tcp/127.0.0.1:")
            for p in ep.peers:
                assert p.connect == ep.orchestrator
                assert p.listen == ([] if mode == "client" else ["tcp/127.0.0.1:0"])


def test_route_source_and_reachable_endpoints():
    assert route_source("127.0.0.1") == route_source("localhost") == "127.0.0.1"
    assert route_source("127.0.0.5") == "127.0.0.1"
    with pytest.raises(ValueError, match="cannot resolve"):
        route_source("no-such-host.invalid")
    orch = ["tcp/127.0.0.1:7000", "tcp/10.200.9.1:7001", "tcp/0.0.0.0:7002"]
    assert reachable(orch, "10.200.9.1") == ["tcp/10.200.9.1:7001", "tcp/10.200.9.1:7002"]
    assert reachable(orch, "127.0.0.1") == ["tcp/127.0.0.1:7000", "tcp/127.0.0.1:7002"]
    assert reachable(["tcp/192.168.1.5:7447"], "10.0.0.2") == ["tcp/192.168.1.5:7447"]  # nothing better known
    assert reachable(["tcp/127.0.0.1:7447"], "10.0.0.2") == []  # never the loopback from another host
    assert split_endpoint("tcp/[fd00::1]:7447#iface=eth0") == ("tcp", "fd00::1", 7447)
    assert split_endpoint("udp/10.0.0.1:9") == ("udp", "10.0.0.1", 9)


def test_an_unresolvable_host_ends_the_run_with_a_clear_error():
    from haptic_coop.orchestrator.engine.run import execute

    ssh = {"launch": "ssh", "address": "no-such-host.invalid", "ssh": {"destination": "pc3"}}
    res = execute(config("three_users_avg.yaml", "zenoh.mode=client", _hosts([{}, {}, ssh])))
    assert res.summary["exit_status"] == 1
    assert res.summary["error"].startswith("orchestrator: hosts[2].address: cannot resolve 'no-such-host.invalid'")


# ---------------------------------------------------------------- launchers


def test_launcher_commands():
    args = ["--run-id", "r1", "--index", "2", "--zenoh", '{"mode":"peer"}']
    assert Launcher().command(args) == [sys.executable, "-m", "haptic_coop.peer", *args]
    netns = NetnsLauncher(netns="lab2").command(args)
    assert netns == ["ip", "netns", "exec", "lab2", sys.executable, "-m", "haptic_coop.peer", *args]
    ssh = SshLauncher(destination="me@pc3", options=("-p", "2222"), python="/opt/hc/bin/python")
    cmd = ssh.command(args)
    assert cmd[:3] == ["ssh", "-p", "2222"] and cmd[3 : 3 + len(SSH_DEFAULT_OPTIONS)] == list(SSH_DEFAULT_OPTIONS)
    assert cmd[-3:-1] == ["--", "me@pc3"]
    # the remote command is one shell word list: the tether, then the peer, quoting intact
    remote = shlex.split(cmd[-1])
    py = "/opt/hc/bin/python"
    assert remote == [py, "-m", "haptic_coop.peer.process.tether", "--", py, "-m", "haptic_coop.peer", *args]
    assert SshLauncher(destination="pc3").interpreter() == "python3"
    assert ssh.describe_exit(255).startswith("ssh me@pc3 failed (status 255")
    assert ssh.describe_exit(-9) == "the ssh client to me@pc3 was killed by SIGKILL"
    assert ssh.describe_exit(0) is None and Launcher().describe_exit(255) is None


@pytest.mark.parametrize("shared", [True, False])
def test_a_local_peer_gets_its_own_group_and_the_clocks_session(shared):
    """Lockstep (shared_scheduling): a process group of its own in the orchestrator's session, one
    autogroup with it; realtime: a session of its own. Either way a terminal's Ctrl-C (sent to the
    foreground group) does not reach it."""
    popen = Launcher().start(["--help"], {}, subprocess.DEVNULL, shared_scheduling=shared)
    try:
        assert os.getpgid(popen.pid) == popen.pid != os.getpgid(0)
        assert (os.getsid(popen.pid) == os.getsid(0)) is shared
    finally:
        popen.wait(30)


def test_a_run_shares_scheduling_in_lockstep_only(monkeypatch):
    seen = []

    def start(self, peer_args, env, out, files=None, *, shared_scheduling=False):
        seen.append(shared_scheduling)
        return subprocess.Popen([sys.executable, "-c", "pass"], stdout=out)  # a peer that ends at once

    monkeypatch.setattr(Launcher, "start", start)
    from haptic_coop.orchestrator.engine.run import execute

    for clock in ("lockstep", "realtime"):
        execute(config("three_users_avg.yaml", f"clock={clock}", "duration_s=0.1"), join_timeout_s=5)
    assert seen == [True] * 3 + [False] * 3  # three peers a run


def test_only_a_peer_whose_parent_is_the_orchestrator_gets_parent_pid():
    launchers = [Launcher(), NetnsLauncher(netns="lab1"), SshLauncher(destination="x")]
    plans = [PeerPlan(i, launcher) for i, launcher in enumerate(launchers)]
    group = PeerGroup("r1", plans)
    has = ["--parent-pid" in p.args for p in group.peers]
    assert has == [True, True, False]


# ---------------------------------------------------------------- the tether (what ssh runs remotely)

CHILD = (
    "import os, sys, time; print(os.environ.get('HC_SECRET'), os.getpid(), flush=True); time.sleep(float(sys.argv[1]))"
)


def _tether(*child_args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "haptic_coop.peer.process.tether", "--", sys.executable, "-c", CHILD, *child_args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _gone(pid: int, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.02)
    return False


def test_tether_hands_the_environment_over_stdin_and_relays_the_status():
    t = _tether("0")
    assert t.stdin is not None and t.stdout is not None
    t.stdin.write(b'{"env": {"HC_SECRET": "s3cr3t"}}\n')
    t.stdin.flush()
    assert t.stdout.readline().split()[0] == b"s3cr3t"  # from stdin, never on a command line
    assert t.wait(30) == 0  # stdin still open: the command ended by itself, its status relayed
    t.stdin.close()


def test_tether_ends_its_command_when_stdin_closes():
    t = _tether("60")
    assert t.stdin is not None and t.stdout is not None
    t.stdin.write(b"\n")
    t.stdin.flush()
    child = int(t.stdout.readline().split()[1])
    assert psutil.pid_exists(child)
    t.stdin.close()  # what sshd does when the session ends
    assert t.wait(10) == 128 + signal.SIGTERM
    assert _gone(child)


def test_tether_killed_takes_its_command_along():
    t = _tether("60")
    assert t.stdin is not None and t.stdout is not None
    t.stdin.write(b"\n")
    t.stdin.flush()
    child = int(t.stdout.readline().split()[1])
    os.kill(t.pid, signal.SIGKILL)  # PR_SET_PDEATHSIG
    t.wait(10)
    assert _gone(child)
    t.stdin.close()


def test_tether_rejects_a_bad_preamble():
    t = _tether("0")
    _, err = t.communicate(b'{"env": {"A": 1}}\n', timeout=30)
    assert t.returncode == 2 and b"first stdin line" in err


# ---------------------------------------------------------------- the lab's skip reasons


def test_the_lab_says_why_it_cannot_be_made(monkeypatch):
    import _netlab

    monkeypatch.setattr(_netlab, "_PROBE", [])
    monkeypatch.setattr(_netlab.os, "geteuid", lambda: 1000)
    assert _netlab.unavailable() == "network namespaces need root (running as uid 1000)"
    monkeypatch.setattr(_netlab, "_PROBE", [])
    monkeypatch.setattr(_netlab.os, "geteuid", lambda: 0)
    monkeypatch.setattr(_netlab.shutil, "which", lambda name: None)
    assert _netlab.unavailable() == "no `ip` command (install iproute2)"
    monkeypatch.setattr(_netlab, "SSHD", "/nonexistent/sshd")
    assert _netlab.sshd_unavailable().startswith("no /nonexistent/sshd (apt-get install -y openssh-server")


def test_the_last_words_of_an_exited_process_are_read_before_they_are_quoted():
    """A process seen to exit may still have its last output in the pipe (``ip netns exec`` saying
    why it could not enter a namespace): ``wait_end`` waits for the pipe's end, and only then is
    everything it wrote in the tail."""
    from haptic_coop.orchestrator.engine.logs import LogPump, error_line

    pump = LogPump()
    try:
        words = [f"line {k}" for k in range(30)] + ["peer 0: error: Cannot open network namespace"]
        p = subprocess.Popen(
            [sys.executable, "-c", f"import sys, time; time.sleep(0.3); print(*{words!r}, sep='\\n')"],
            stdout=subprocess.PIPE,
        )
        assert p.stdout is not None
        pump.add(0, p.stdout, None)
        p.wait(20)
        assert pump.wait_end(0, 10)
        assert pump.tail(0)[-len(words) :] == words
        assert error_line(pump.tail(0), 0) == words[-1]
        held = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"], stdout=subprocess.PIPE)
        assert held.stdout is not None
        pump.add(1, held.stdout, None)
        t0 = time.monotonic()
        assert not pump.wait_end(1, 0.3) and time.monotonic() - t0 >= 0.3  # still open: it waited, then said so
        held.kill()
        held.wait()
    finally:
        pump.close()
