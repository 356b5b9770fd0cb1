"""One-way latency of a state message between two processes: Zenoh vs a raw UDP socket.

    .venv/bin/python benchmarks/bench_latency.py [--samples 5000] [--interval-ms 1.0] [--json out.json]

Two OS processes ping-pong one state message (network.codec, ~40 bytes) ``--samples``
times, one exchange every ``--interval-ms`` (1 ms mimics the 1 kHz loop; 0 = back to back).
Every message carries its send time (time.time_ns()); the receiver takes the arrival time
at the point the peer would hand the payload to its Inbox (the Zenoh subscriber callback;
the socket's recv for UDP), so each leg is a true one-way latency on one host clock. Both
directions are pooled.

Zenoh, as the peers use it: sessions configured explicitly (mode peer, listen
tcp/127.0.0.1:<free port>, connect to the other, multicast scouting off), publisher with
express=True, priority REAL_TIME, congestion control BLOCK, reliability RELIABLE,
callback subscriber. UDP: a blocking socket on 127.0.0.1 each side, the floor for any
transport made of Python processes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import socket
import threading
import time
from pathlib import Path

import numpy as np

from network.wire.codec import decode_state, encode_state

RUN = "bench"
WARMUP = 200


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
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


def _zenoh_session(listen_port: int, connect_port: int, lowlatency: bool = False):
    import zenoh

    conf = {
        "mode": "peer",
        "listen": {"endpoints": [f"tcp/127.0.0.1:{listen_port}"]},
        "connect": {"endpoints": [f"tcp/127.0.0.1:{connect_port}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    if lowlatency:
        # Zenoh's low-latency unicast transport: no batching/QoS lanes (priority is then moot).
        conf["transport"] = {"unicast": {"lowlatency": True, "qos": {"enabled": False}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def _publisher(session, key: str):
    import zenoh

    return session.declare_publisher(
        key,
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def _zenoh_echo(port: int, peer_port: int, n: int, out, lowlatency: bool) -> None:
    session = _zenoh_session(port, peer_port, lowlatency)
    pub = _publisher(session, f"haptic/{RUN}/svo/1")
    lat: list[int] = []
    done = threading.Event()

    def on_sample(sample):
        now = time.time_ns()
        msg = decode_state(sample.payload.to_bytes())
        if msg.step >= 1:  # step 0: handshake pings
            lat.append(now - msg.send_ns)
        pub.put(encode_state(RUN, 1, msg.step, 0.0, 0.0, time.time_ns()))
        if len(lat) >= n:
            done.set()

    sub = session.declare_subscriber(f"haptic/{RUN}/svo/0", on_sample)
    done.wait(60.0)
    time.sleep(0.2)
    out.send(lat)
    sub.undeclare()
    session.close()


def bench_zenoh(samples: int, interval_s: float, lowlatency: bool = False) -> np.ndarray:
    pa, pb = free_port(), free_port()
    ctx = mp.get_context("spawn")
    rx, tx = ctx.Pipe(duplex=False)
    session = _zenoh_session(pa, pb, lowlatency)
    pub = _publisher(session, f"haptic/{RUN}/svo/0")
    lat: list[int] = []
    got = threading.Event()

    def on_sample(sample):
        now = time.time_ns()
        msg = decode_state(sample.payload.to_bytes())
        if msg.step >= 1:
            lat.append(now - msg.send_ns)
        got.set()

    sub = session.declare_subscriber(f"haptic/{RUN}/svo/1", on_sample)
    # Handshake pings carry step 0; both sides count only steps >= 1.
    child = ctx.Process(target=_zenoh_echo, args=(pb, pa, samples + WARMUP, tx, lowlatency), daemon=True)
    child.start()
    deadline = time.monotonic() + 30
    while not got.is_set():  # until both sessions see each other's subscriber
        if time.monotonic() > deadline:
            raise RuntimeError("zenoh sessions did not connect")
        pub.put(encode_state(RUN, 0, 0, 0.0, 0.0, time.time_ns()))
        got.wait(0.05)
    time.sleep(0.2)
    next_t = time.perf_counter()
    for k in range(samples + WARMUP):
        next_t += interval_s
        while time.perf_counter() < next_t:
            pass
        got.clear()
        pub.put(encode_state(RUN, 0, k + 1, 0.0, 0.0, time.time_ns()))
        if not got.wait(1.0):
            break
    back = rx.recv()
    child.join(5)
    sub.undeclare()
    session.close()
    return np.array(lat[WARMUP:] + back[WARMUP:], dtype=float) / 1e3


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
    args = ap.parse_args(argv)
    interval = args.interval_ms / 1000.0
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
