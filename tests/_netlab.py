"""A lab of hosts on one machine: N network namespaces joined by veth pairs to one bridge.

    with Lab(3) as lab:                  # or the `netlab` fixtures of tests/test_run_hosts.py
        lab.names                        # ["hcl-<tag>-0", …]: the namespaces
        lab.addresses                    # ["10.200.<k>.11", …]: namespace i's address
        lab.gateway                      # "10.200.<k>.1": this machine's address on the bridge
        lab.hosts()                      # a config `hosts` section: one netns peer per namespace
        lab.link_down(1)                 # `ip link set <veth of namespace 1> down`

Addresses come from the private test range 10.200.<k>.0/24, <k> the first subnet no
address or route of this machine uses (chosen under a lock, so two labs at once differ).
Nothing is routed beyond the bridge. Every name carries ``<tag>`` = the creator's pid (hex)
and a counter, so :func:`remove_stale` deletes what a crashed earlier run left behind
(creator gone), and :meth:`Lab.down` (always called: context manager, fixtures' finally)
kills whatever still runs inside the namespaces, then deletes them and the bridge.

Needs root and iproute2 (:func:`unavailable` says why not). Also usable by hand and by
benchmarks: ``python tests/_netlab.py up 3`` makes a lab, prints its namespaces and a
`hosts` section for a config, and removes it on Ctrl-C; ``python tests/_netlab.py down``
removes every lab whose creator is gone.
"""

from __future__ import annotations

import fcntl
import ipaddress
import itertools
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

NETNS_PREFIX = "hcl-"  # namespaces hcl-<tag>-<i>
BRIDGE_PREFIX = "hcb"  # bridge hcb<tag>
VETH_PREFIX = "hcv"  # veth ends hcv<tag>n<i> (bridge side), hcp<tag>n<i> (namespace side)
RANGE = "10.200"  # 10.200.<k>.0/24, k in 1 … 254
LOCK = "/tmp/haptic-coop-netlab.lock"
_NAME = re.compile(r"^hc[lbvp]-?([0-9a-f]+)_(\d+)")
_SEQ = itertools.count()
_PROBE: list[str | None] = []  # unavailable()'s answer, once


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if _PROBE:
        return _PROBE[0]
    reason = None
    if not sys.platform.startswith("linux"):
        reason = f"network namespaces are Linux only (this is {sys.platform})"
    elif os.geteuid() != 0:
        reason = f"network namespaces need root (running as uid {os.geteuid()})"
    elif shutil.which("ip") is None:
        reason = "no `ip` command (install iproute2)"
    else:
        probe = f"{NETNS_PREFIX}{os.getpid():x}_probe"
        made = ip("netns", "add", probe, check=False)
        if made.returncode != 0:
            reason = f"cannot create a network namespace: {made.stderr.strip()}"
        ip("netns", "del", probe, check=False)
    _PROBE.append(reason)
    return reason


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def netns_pids(name: str) -> list[int]:
    """The processes inside namespace ``name`` (empty if it is gone)."""
    out = ip("netns", "pids", name, check=False)
    return [int(p) for p in out.stdout.split()] if out.returncode == 0 else []


def _kill_inside(names: list[str]) -> None:
    """SIGKILL every process in these namespaces (ours: started by this lab's tests), wait until gone."""
    deadline = time.monotonic() + 5.0
    while True:
        pids = [p for n in names for p in netns_pids(n)]
        if not pids or time.monotonic() > deadline:
            return
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.05)


def _our_names() -> tuple[list[str], list[str]]:
    """(namespaces, links) carrying a lab prefix on this machine."""
    spaces = [line.split()[0] for line in ip("netns", "list", check=False).stdout.splitlines() if line.strip()]
    links = [
        line.split(":")[1].strip().split("@")[0]
        for line in ip("-o", "link", "show", check=False).stdout.splitlines()
        if ":" in line
    ]
    return [s for s in spaces if s.startswith(NETNS_PREFIX)], [
        link for link in links if link.startswith((BRIDGE_PREFIX, VETH_PREFIX))
    ]


def remove_stale() -> list[str]:
    """Delete the namespaces, bridges and veths of labs whose creating process is gone; returns their names."""
    spaces, links = _our_names()
    stale_spaces = [s for s in spaces if (m := _NAME.match(s)) and not _alive(int(m.group(1), 16))]
    stale_links = [link for link in links if (m := _NAME.match(link)) and not _alive(int(m.group(1), 16))]
    _kill_inside(stale_spaces)
    for s in stale_spaces:
        ip("netns", "del", s, check=False)
    for link in stale_links:
        ip("link", "del", link, check=False)
    return stale_spaces + stale_links


def _free_subnet() -> int:
    """The first k in 1 … 254 with no address or route of this machine in 10.200.k.0/24."""
    used = ip("-o", "-4", "addr", "show", check=False).stdout + ip("-4", "route", "show", check=False).stdout
    for k in range(1, 255):
        net = ipaddress.ip_network(f"{RANGE}.{k}.0/24")
        if not any(ipaddress.ip_address(a) in net for a in re.findall(r"(\d+\.\d+\.\d+\.\d+)", used)):
            return k
    raise RuntimeError(f"no free /24 left in {RANGE}.0.0/16")


class Lab:
    """N namespaces on one bridge (see the module docstring). ``up()`` then ``down()``, or ``with``."""

    def __init__(self, n: int):
        if not 1 <= n <= 9:
            raise ValueError(f"a lab has 1 … 9 namespaces, got {n}")
        self.n = n
        tag = f"{os.getpid():x}_{next(_SEQ)}"
        self.tag = tag
        self.names = [f"{NETNS_PREFIX}{tag}-{i}" for i in range(n)]
        self.bridge = f"{BRIDGE_PREFIX}{tag}"
        self.veths = [f"{VETH_PREFIX}{tag}n{i}" for i in range(n)]  # bridge side
        self.inner = [f"hcp{tag}n{i}" for i in range(n)]  # namespace side
        self.subnet = 0
        self.gateway = ""
        self.addresses: list[str] = []

    def __enter__(self) -> "Lab":
        try:
            self.up()
        except BaseException:
            self.down()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.down()

    def up(self) -> None:
        with open(LOCK, "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # the subnet is taken once the bridge has its address
            self.subnet = _free_subnet()
            base = f"{RANGE}.{self.subnet}"
            self.gateway = f"{base}.1"
            self.addresses = [f"{base}.{11 + i}" for i in range(self.n)]
            ip("link", "add", self.bridge, "type", "bridge")
            ip("addr", "add", f"{self.gateway}/24", "dev", self.bridge)
        ip("link", "set", self.bridge, "up")
        for name, veth, inner, addr in zip(self.names, self.veths, self.inner, self.addresses, strict=True):
            ip("netns", "add", name)
            ip("link", "add", veth, "type", "veth", "peer", "name", inner, "netns", name)
            ip("link", "set", veth, "master", self.bridge, "up")
            ip("-n", name, "addr", "add", f"{addr}/24", "dev", inner)
            ip("-n", name, "link", "set", inner, "up")
            ip("-n", name, "link", "set", "lo", "up")
        self._wait_reachable()

    def _wait_reachable(self, timeout_s: float = 5.0) -> None:
        """Until every namespace's address answers (a TCP connect refused is an answer)."""
        deadline = time.monotonic() + timeout_s
        for addr in self.addresses:
            while True:
                try:
                    socket.create_connection((addr, 9), timeout=0.5).close()
                    break
                except ConnectionRefusedError:
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"lab: {addr} not reachable from the bridge") from None
                    time.sleep(0.05)

    def down(self) -> None:
        """Kill what runs inside, delete the namespaces, the veths and the bridge. Idempotent."""
        _kill_inside([n for n in self.names if n in self.existing()])
        for name in self.names:
            ip("netns", "del", name, check=False)
        for veth in self.veths:
            ip("link", "del", veth, check=False)
        ip("link", "del", self.bridge, check=False)

    def existing(self) -> list[str]:
        """This lab's namespaces and links that exist now (empty after down())."""
        spaces, links = _our_names()
        mine = set(self.names) | set(self.veths) | {self.bridge}
        return [x for x in spaces + links if x in mine]

    def pids(self, i: int | None = None) -> list[int]:
        """The processes inside namespace i (every namespace of the lab if None)."""
        return [p for n in (self.names if i is None else [self.names[i]]) for p in netns_pids(n)]

    def link_down(self, i: int) -> None:
        """Cut namespace i off: its veth's bridge end goes down (packets to and from it are dropped)."""
        ip("link", "set", self.veths[i], "down")

    def exec_argv(self, i: int, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.names[i], *argv]

    def hosts(self, indices: list[int] | None = None, **extra) -> list[dict]:
        """A `hosts` config section: user j's peer in namespace ``indices[j]`` (default j), via netns."""
        picks = range(self.n) if indices is None else indices
        return [{"launch": "netns", "netns": self.names[i], "address": self.addresses[i], **extra} for i in picks]


# ---------------------------------------------------------------- an ssh server inside a namespace

SSHD = "/usr/sbin/sshd"


def sshd_unavailable() -> str | None:
    """Why an sshd cannot be started here (None: it can)."""
    if not os.path.exists(SSHD):
        return f"no {SSHD} (apt-get install -y openssh-server; .ci/run installs it when it can)"
    if shutil.which("ssh") is None or shutil.which("ssh-keygen") is None:
        return "no ssh / ssh-keygen client (apt-get install -y openssh-client)"
    return None


class Sshd:
    """An sshd listening on namespace i's address, port 22, accepting one fresh key for root.

    ``options`` are the ssh client options a config's ``hosts[].ssh.options`` needs to log in
    (the key, no host-key check). Its own host key, config and pid file live in ``folder``."""

    def __init__(self, lab: Lab, i: int, folder: str):
        self.lab, self.i, self.folder = lab, i, folder
        self.address = lab.addresses[i]
        self.key = os.path.join(folder, "id_ed25519")
        self.popen: subprocess.Popen | None = None
        self.options = [
            "-i", self.key,
            "-o", "StrictHostKeyChecking=no",
            "-o", "UserKnownHostsFile=/dev/null",
            "-o", "LogLevel=ERROR",
            "-o", "ConnectTimeout=5",
        ]  # fmt: skip

    def __enter__(self) -> "Sshd":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        f = self.folder
        for name in ("host_ed25519", "id_ed25519"):
            subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", os.path.join(f, name)], check=True)
        shutil.copy(self.key + ".pub", os.path.join(f, "authorized_keys"))
        conf = os.path.join(f, "sshd_config")
        with open(conf, "w") as out:
            out.write(
                f"ListenAddress {self.address}:22\nHostKey {f}/host_ed25519\n"
                f"AuthorizedKeysFile {f}/authorized_keys\nPidFile {f}/sshd.pid\n"
                "PermitRootLogin prohibit-password\nPasswordAuthentication no\nKbdInteractiveAuthentication no\n"
                "UsePAM no\nStrictModes no\nUseDNS no\nLogLevel ERROR\n"
            )
        os.makedirs("/run/sshd", exist_ok=True)  # its privilege-separation folder
        self.popen = subprocess.Popen(
            self.lab.exec_argv(self.i, [SSHD, "-D", "-e", "-f", conf]),
            stdout=open(os.path.join(f, "sshd.log"), "wb"),
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.monotonic() + 10.0
        while True:  # until it accepts connections
            try:
                socket.create_connection((self.address, 22), timeout=0.5).close()
                return
            except OSError:
                if self.popen.poll() is not None or time.monotonic() > deadline:
                    log = open(os.path.join(f, "sshd.log")).read()
                    raise RuntimeError(f"sshd did not start: {log.strip()[-500:]}") from None
                time.sleep(0.05)

    def session_pids(self) -> list[int]:
        """Processes in its namespace other than the listening sshd (sessions, remote commands)."""
        own = self.popen.pid if self.popen else None
        return [p for p in self.lab.pids(self.i) if p != own]

    def stop(self) -> None:
        if self.popen is not None and self.popen.poll() is None:
            os.killpg(self.popen.pid, signal.SIGTERM)
            try:
                self.popen.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(5)


# ---------------------------------------------------------------- sockets of a process, any namespace

_TCP_STATES = {"01": "ESTABLISHED", "0A": "LISTEN"}


@dataclass(frozen=True)
class Sock:
    proto: str  # tcp, tcp6, udp, udp6
    local: tuple[str, int]
    remote: tuple[str, int]
    state: str  # LISTEN, ESTABLISHED, or the kernel's hex code


def _addr(hexaddr: str) -> tuple[str, int]:
    host, port = hexaddr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1]), int(port, 16)
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))  # four little-endian words
    return socket.inet_ntop(socket.AF_INET6, words), int(port, 16)


def sockets(pid: int) -> list[Sock]:
    """The inet sockets process ``pid`` holds, read from /proc/<pid>/net/* of *its* namespace
    (psutil reads the caller's namespace, so it sees nothing of a process in another one)."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    except OSError:
        return []
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        try:
            with open(f"/proc/{pid}/net/{proto}") as f:
                lines = f.read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 9 and cols[9] in inodes:
                state = _TCP_STATES.get(cols[3], cols[3]) if proto.startswith("tcp") else "UDP"
                out.append(Sock(proto, _addr(cols[1]), _addr(cols[2]), state))
    return out


def main(argv: list[str]) -> int:
    if argv[:1] == ["down"]:
        print("removed:", " ".join(remove_stale()) or "nothing")
        return 0
    if argv[:1] == ["up"] and len(argv) == 2:
        reason = unavailable()
        if reason:
            print(reason, file=sys.stderr)
            return 1
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
        with Lab(int(argv[1])) as lab:
            print(json.dumps({"namespaces": lab.names, "gateway": lab.gateway, "hosts": lab.hosts()}, indent=2))
            print("up; Ctrl-C removes it", flush=True)
            try:
                signal.pause()
            except KeyboardInterrupt:
                pass
        return 0
    print("usage: _netlab.py up N | down", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
