"""What Zenoh adds to a state message on its TCP stream, and what the codec costs per message.

    .venv/bin/python benchmarks/bench_wire_overhead.py [--messages 2000] [--run-id-chars 40]

Framing: two Zenoh sessions configured as the peers configure them (network.transport: mode
peer, explicit endpoints, multicast scouting off); the receiver listens on one port, the
sender connects through a byte-counting TCP relay in this process, and publishes on
``svo/<i>`` with the peers' state publisher (express, REAL_TIME, reliable, BLOCK) while the
receiver subscribes to ``svo/*`` as a peer does. After a warm-up, ``--messages`` puts at
1 kHz; the relay's byte count in the sender→receiver direction, divided by the count,
minus the payload, is Zenoh's framing per message (keep-alives included, a fraction of a
byte). The shim counts it in network.shim.schedule.ZENOH_FRAMING_BYTES.

Codec: encode_state and decode_state of one message, best of five timeit runs each.
"""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time
import timeit

from haptic_coop.network.transport import free_ports, open_session, state_publisher
from haptic_coop.network.wire import keys
from haptic_coop.network.wire.codec import decode_state, encode_state


class Relay:
    """A TCP relay on 127.0.0.1 that counts the bytes it passes, per direction."""

    def __init__(self, listen_port: int, target_port: int):
        self.listen_port, self.target_port = listen_port, target_port
        self.up = 0  # connecting side → target
        self.lock = threading.Lock()
        self.server = socket.create_server(("127.0.0.1", listen_port))
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            client, _ = self.server.accept()
            target = socket.create_connection(("127.0.0.1", self.target_port))
            threading.Thread(target=self._pump, args=(client, target, True), daemon=True).start()
            threading.Thread(target=self._pump, args=(target, client, False), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, up: bool) -> None:
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                return
            if not data:
                return
            if up:
                with self.lock:
                    self.up += len(data)
            dst.sendall(data)


def framing(messages: int, run_id: str) -> dict:
    port, relay_port = free_ports(2)
    relay = Relay(relay_port, port)
    zc = {"mode": "peer", "multicast_scouting": False}
    receiver = open_session(zc, [f"tcp/127.0.0.1:{port}"])
    got = []
    sub = receiver.declare_subscriber(keys.svo_state(run_id), lambda sample: got.append(1))
    sender = open_session(zc, [], [f"tcp/127.0.0.1:{relay_port}"])
    time.sleep(1.5)
    pub = state_publisher(sender, keys.svo_state(run_id, 1))
    for k in range(200):  # warm-up: declarations, routing
        pub.put(encode_state(run_id, 1, k, 0.1, 0.2, time.time_ns()))
        time.sleep(0.001)
    time.sleep(0.5)
    with relay.lock:
        start = relay.up
    received, payload = len(got), 0
    for k in range(1000, 1000 + messages):
        data = encode_state(run_id, 1, k, 0.1, 0.2, time.time_ns())
        payload += len(data)
        pub.put(data)
        time.sleep(0.001)
    time.sleep(0.5)
    with relay.lock:
        stream = relay.up - start
    out = {
        "messages": messages,
        "received": len(got) - received,
        "payload_bytes_per_message": payload / messages,
        "stream_bytes_per_message": stream / messages,
        "zenoh_framing_bytes_per_message": (stream - payload) / messages,
    }
    sub.undeclare()
    sender.close()
    receiver.close()
    return out


def codec_cost(run_id: str) -> dict:
    payload = encode_state(run_id, 3, 5000, 0.1, 0.2, 1_700_000_000_000_000_000)
    n = 100_000
    t_ns = 1_700_000_000_000_000_000
    enc = min(timeit.repeat(lambda: encode_state(run_id, 3, 5000, 0.1, 0.2, t_ns), number=n, repeat=5))
    dec = min(timeit.repeat(lambda: decode_state(payload), number=n, repeat=5))
    return {"bytes": len(payload), "encode_ns": enc / n * 1e9, "decode_ns": dec / n * 1e9}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=2000)
    ap.add_argument("--run-id-chars", type=int, default=40)
    args = ap.parse_args()
    run_id = "r" * args.run_id_chars
    print(json.dumps({"framing": framing(args.messages, run_id), "codec": codec_cost(run_id)}, indent=2))


if __name__ == "__main__":
    main()
