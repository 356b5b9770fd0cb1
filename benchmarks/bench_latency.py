"""One-way latency of a state message between two processes: Zenoh vs a raw UDP socket, and
across network namespaces vs the loopback.

    .venv/bin/python benchmarks/bench_latency.py [--samples 5000] [--interval-ms 1.0] [--json out.json]
    sudo .venv/bin/python benchmarks/bench_latency.py --hosts [--pairs 3] [--samples 2000] [--json out.json]

Two OS processes ping-pong one state message (network.wire.codec, ~40 bytes) ``--samples``
times, one exchange every ``--interval-ms`` (1 ms mimics the 1 kHz loop; 0 = back to back).
Every message carries its send time (time.time_ns()); the receiver takes the arrival time
at the point the peer would hand the payload to its Inbox (the Zenoh subscriber callback;
the socket's recv for UDP), so each leg is a true one-way latency on one host clock (network
namespaces share it). Both directions are pooled.

Zenoh, as the peers use it: sessions configured explicitly (listen, connect, multicast
scouting off), publisher with express=True, priority REAL_TIME, congestion control BLOCK,
reliability RELIABLE, callback subscriber. UDP: a blocking socket on 127.0.0.1 each side,
the floor for any transport made of Python processes.

``--hosts`` (root: it makes a lab of two network namespaces on a bridge, tests/_netlab.py)
measures three arms, alternated arm by arm in each of ``--pairs`` rounds (A B C A B C …):

* ``loopback``: both processes on 127.0.0.1 (Zenoh peers), the baseline;
* ``netns-peer``: one process per namespace, Zenoh peers connected directly over the veth
  pairs and the bridge (the ``peer`` topology's state path);
* ``netns-router``: one process per namespace, both Zenoh clients of a router session in
  this process on the bridge address (the ``client`` topology's state path).

It reports each arm's p50 / p99 per round, the ratio of each namespace arm's p50 to the
loopback p50 of the same round (median over the rounds), the bytes the bridge delivered to
this machine's own stack per message (the router's traffic: about the message's size on the
wire in the router arm, about nothing in the peer arm, whose frames the bridge forwards
between the namespaces), and the CPU steal over the run (from /proc/stat).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import multiprocessing as mp
import os
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

from haptic_coop.network.wire.codec import decode_state, encode_state
from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between

TESTS = Path(__file__).resolve().parents[1] / "tests"  # the lab helper (tests/_netlab.py)
CLONE_NEWNET = 0x40000000

RUN = "bench"
WARMUP = 200


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- UDP


def _udp_echo(port: int, peer_port: int, n: int, out) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(10.0)
    lat = []
    try:
        for _ in range(n):
            data, _addr = sock.recvfrom(512)
            now = time.time_ns()
            msg = decode_state(data)
            lat.append(now - msg.send_ns)
            sock.sendto(encode_state(RUN, 1, msg.step, 0.0, 0.0, time.time_ns()), ("127.0.0.1", peer_port))
    except socket.timeout:
        pass
    out.send(lat)


def bench_udp(samples: int, interval_s: float) -> np.ndarray:
    pa, pb = free_port(), free_port()
    ctx = mp.get_context("spawn")
    rx, tx = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_udp_echo, args=(pb, pa, samples + WARMUP, tx), daemon=True)
    child.start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", pa))
    sock.settimeout(1.0)
    time.sleep(0.5)  # the child binds its socket
    lat = []
    next_t = time.perf_counter()
    for k in range(samples + WARMUP):
        next_t += interval_s
        while time.perf_counter() < next_t:
            pass  # spin, as a 1 kHz loop's busy-wait tail would
        sock.sendto(encode_state(RUN, 0, k, 0.0, 0.0, time.time_ns()), ("127.0.0.1", pb))
        data = sock.recv(512)
        lat.append(time.time_ns() - decode_state(data).send_ns)
    back = rx.recv()
    child.join(5)
    return np.array(lat[WARMUP:] + back[WARMUP:], dtype=float) / 1e3


# ---------------------------------------------------------------- Zenoh


def _zenoh_conf(mode: str, listen: list[str], connect: list[str], lowlatency: bool = False) -> str:
    conf: dict = {
        "mode": mode,
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if lowlatency:
        # Zenoh's low-latency unicast transport: no batching/QoS lanes (priority is then moot).
        conf["transport"] = {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}
    return json.dumps(conf)


def _publisher(session, key: str):
    import zenoh

    return session.declare_publisher(
        key,
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def _enter_netns(name: str) -> None:
    """Move this (still single-threaded) process into network namespace ``name`` (``ip netns``'s)."""
    fd = os.open(f"/run/netns/{name}", os.O_RDONLY)
    try:
        if ctypes.CDLL(None, use_errno=True).setns(fd, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns({name})")
    finally:
        os.close(fd)


def _zenoh_side(role: str, netns: str | None, conf: str, n: int, interval_s: float, out) -> None:
    """One end of the ping-pong: ``ping`` paces the exchanges, ``echo`` answers each one.
    Sends back the one-way latencies [ns] of the messages it received (handshakes excluded)."""
    if netns:
        _enter_netns(netns)
    import zenoh

    session = zenoh.open(zenoh.Config.from_json5(conf))
    me, other = (0, 1) if role == "ping" else (1, 0)
    pub = _publisher(session, f"haptic/{RUN}/svo/{me}")
    lat: list[int] = []
    got, done = threading.Event(), threading.Event()

    def on_sample(sample):
        now = time.time_ns()
        msg = decode_state(sample.payload.to_bytes())
        if msg.step >= 1:  # step 0: handshake pings
            lat.append(now - msg.send_ns)
        if role == "echo":
            pub.put(encode_state(RUN, 1, msg.step, 0.0, 0.0, time.time_ns()))
            if msg.step >= n:
                done.set()
        got.set()

    sub = session.declare_subscriber(f"haptic/{RUN}/svo/{other}", on_sample)
    if role == "ping":
        deadline = time.monotonic() + 30
        while not got.is_set():  # until both sessions see each other's subscriber
            if time.monotonic() > deadline:
                raise RuntimeError("zenoh sessions did not connect")
            pub.put(encode_state(RUN, 0, 0, 0.0, 0.0, time.time_ns()))
            got.wait(0.05)
        time.sleep(0.2)
        next_t = time.perf_counter()
        for k in range(1, n + 1):
            next_t += interval_s
            while time.perf_counter() < next_t:
                pass  # spin, as a 1 kHz loop's busy-wait tail would
            got.clear()
            pub.put(encode_state(RUN, 0, k, 0.0, 0.0, time.time_ns()))
            if not got.wait(1.0):
                break
    else:
        done.wait(120.0)
    time.sleep(0.2)
    out.send(lat[WARMUP:])
    sub.undeclare()
    session.close()


def bench_pair(ping: tuple, echo: tuple, samples: int, interval_s: float) -> np.ndarray:
    """One-way latencies [µs] of a ping-pong between two child processes; ``ping`` / ``echo``:
    (network namespace or None, zenoh config JSON)."""
    ctx = mp.get_context("spawn")
    pipes, children = [], []
    for role, (netns, conf) in (("echo", echo), ("ping", ping)):
        rx, tx = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_zenoh_side, args=(role, netns, conf, samples + WARMUP, interval_s, tx), daemon=True)
        child.start()
        pipes.append(rx)
        children.append(child)
        time.sleep(0.3)  # the echo side listens before the ping side connects
    lat = []
    for rx in pipes:
        if rx.poll(samples * max(interval_s, 0.001) * 4 + 60):
            lat += rx.recv()
    for child in children:
        child.join(5)
        if child.is_alive():
            child.kill()
    return np.array(lat, dtype=float) / 1e3


def bench_zenoh(samples: int, interval_s: float, lowlatency: bool = False) -> np.ndarray:
    pa, pb = free_port(), free_port()
    a = _zenoh_conf("peer", [f"tcp/127.0.0.1:{pa}"], [], lowlatency)
    b = _zenoh_conf("peer", [f"tcp/127.0.0.1:{pb}"], [f"tcp/127.0.0.1:{pa}"], lowlatency)
    return bench_pair((None, b), (None, a), samples, interval_s)


# ---------------------------------------------------------------- across network namespaces


def bridge_rx_bytes(bridge: str) -> int:
    """Bytes the bridge passed up to this machine's own stack (not those it forwarded between ports)."""
    return int(Path(f"/sys/class/net/{bridge}/statistics/rx_bytes").read_text())


def bench_hosts(pairs: int, samples: int, interval_s: float) -> dict:
    """The three arms of ``--hosts``, alternated round by round (see the module docstring). Long
    because it is one measurement protocol: lab, rounds, arms, ratios, steal."""
    sys.path.insert(0, str(TESTS))
    import _netlab
    import zenoh

    reason = _netlab.unavailable()
    if reason:
        raise SystemExit(f"--hosts: {reason}")
    _netlab.remove_stale()
    arms: dict[str, list[dict]] = {"loopback": [], "netns-peer": [], "netns-router": []}
    steal0, load0 = cpu_ticks(), os.getloadavg()[0]
    with _netlab.Lab(2) as lab:
        a0, a1 = lab.addresses
        for _ in range(pairs):
            for arm in arms:
                router = None
                if arm == "loopback":
                    p = free_port()
                    echo = (None, _zenoh_conf("peer", [f"tcp/127.0.0.1:{p}"], []))
                    ping = (None, _zenoh_conf("peer", ["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{p}"]))
                elif arm == "netns-peer":
                    echo = (lab.names[0], _zenoh_conf("peer", [f"tcp/{a0}:7447"], []))
                    ping = (lab.names[1], _zenoh_conf("peer", [f"tcp/{a1}:0"], [f"tcp/{a0}:7447"]))
                else:
                    ep = f"tcp/{lab.gateway}:{free_port(lab.gateway)}"
                    router = zenoh.open(zenoh.Config.from_json5(_zenoh_conf("router", [ep], [])))
                    echo = (lab.names[0], _zenoh_conf("client", [], [ep]))
                    ping = (lab.names[1], _zenoh_conf("client", [], [ep]))
                rx0 = bridge_rx_bytes(lab.bridge)
                lat = bench_pair(ping, echo, samples, interval_s)
                rx = bridge_rx_bytes(lab.bridge) - rx0
                if router is not None:
                    router.close()
                arms[arm].append({**summary(lat), "bridge_rx_bytes_per_message": rx / max(1, lat.size)})
    steal = steal_between(steal0, cpu_ticks()) or 0.0
    ratios = {
        arm: [r["p50_us"] / base["p50_us"] for r, base in zip(arms[arm], arms["loopback"], strict=True)]
        for arm in ("netns-peer", "netns-router")
    }
    return {
        "rounds": arms,
        "ratio_p50_to_loopback": {arm: {"per_round": v, "median": float(np.median(v))} for arm, v in ratios.items()},
        "cpu_steal_fraction": steal,
        "load_average_1min": [load0, os.getloadavg()[0]],  # before, after: others sharing the machine
    }


def print_hosts(res: dict, args) -> None:
    print(f"one-way latency, {args.samples} exchanges every {args.interval_ms} ms per arm, {args.pairs} rounds")
    print(f"{'arm':<14}{'round':>6}{'n':>7}{'p50 µs':>9}{'p99 µs':>9}{'max µs':>9}{'bridge B/msg':>14}")
    for arm, rounds in res["rounds"].items():
        for k, r in enumerate(rounds):
            print(
                f"{arm:<14}{k:>6}{r['n']:>7}{r['p50_us']:>9.1f}{r['p99_us']:>9.1f}{r['max_us']:>9.1f}"
                f"{r['bridge_rx_bytes_per_message']:>14.1f}"
            )
    for arm, r in res["ratio_p50_to_loopback"].items():
        rounds = ", ".join(f"{x:.2f}" for x in r["per_round"])
        print(f"{arm} / loopback, p50: median ×{r['median']:.2f} (rounds: {rounds})")
    load = res["load_average_1min"]
    print(
        f"CPU steal during the run: {100 * res['cpu_steal_fraction']:.2f} %; load average {load[0]:.1f} → {load[1]:.1f}"
    )


# ---------------------------------------------------------------- report


def summary(lat_us: np.ndarray) -> dict:
    return {
        "n": int(lat_us.size),
        "p50_us": float(np.percentile(lat_us, 50)),
        "p99_us": float(np.percentile(lat_us, 99)),
        "max_us": float(lat_us.max()),
        "mean_us": float(lat_us.mean()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=5000, help="exchanges per transport (each gives 2 one-way samples)")
    ap.add_argument("--interval-ms", type=float, default=1.0, help="time between exchanges; 0 = back to back")
    ap.add_argument(
        "--lowlatency", action="store_true", help="also measure Zenoh with transport.unicast.lowlatency (QoS off)"
    )
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--hosts", action="store_true", help="across network namespaces vs loopback (root)")
    ap.add_argument("--pairs", type=int, default=3, help="--hosts: rounds of the three arms (at least 3)")
    args = ap.parse_args(argv)
    interval = args.interval_ms / 1000.0
    if args.hosts:
        if args.pairs < 3:
            ap.error(f"--pairs: at least 3 rounds, got {args.pairs}")
        res = bench_hosts(args.pairs, args.samples, interval)
        print_hosts(res, args)
        if args.json:
            args.json.write_text(json.dumps({"args": vars(args) | {"json": str(args.json)}, **res}, indent=2))
        return 0
    results = {"udp": summary(bench_udp(args.samples, interval)), "zenoh": summary(bench_zenoh(args.samples, interval))}
    if args.lowlatency:
        results["zenoh-lowlat"] = summary(bench_zenoh(args.samples, interval, lowlatency=True))
    ratio = {k: results["zenoh"][k] / results["udp"][k] for k in ("p50_us", "p99_us")}
    print(f"one-way latency, {args.samples} exchanges every {args.interval_ms} ms, both directions pooled")
    print(f"{'transport':<14}{'n':>8}{'p50 µs':>10}{'p99 µs':>10}{'max µs':>10}{'mean µs':>10}")
    for name, r in results.items():
        print(f"{name:<14}{r['n']:>8}{r['p50_us']:>10.1f}{r['p99_us']:>10.1f}{r['max_us']:>10.1f}{r['mean_us']:>10.1f}")
    print(f"zenoh/udp: p50 ×{ratio['p50_us']:.2f}, p99 ×{ratio['p99_us']:.2f}")
    if args.json:
        args.json.write_text(
            json.dumps({"args": vars(args) | {"json": str(args.json)}, **results, "ratio": ratio}, indent=2)
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
