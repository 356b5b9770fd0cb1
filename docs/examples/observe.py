"""Follow a live haptic-coop run from outside: every peer's SVO state, decoded and checked here.

    python observe.py RUN_ID ENDPOINT CREDENTIALS [--mode client|peer] [--timeout S] [--json FILE]

RUN_ID, ENDPOINT and CREDENTIALS are in the line ``orchestrator run`` prints on stderr before
its peers start: ``run <run id>: orchestrator on <endpoint>[, …]; credentials <path>``. Needs
only eclipse-zenoh 1.x and msgpack; the format is docs/wire.md. Start it before the run's step 0:
states published before its subscription reached a peer are missed, and counted as missed.
Both wire versions are read: 2, one pair [x, v] (traditional, averaged: the copy's x_O, ẋ_O;
centralized: a user's device, the server's object), and 3 (wave: a pair per receiver, kept
whole). It stops on ctl/exit (the run is over) or at --timeout.
"""

import argparse
import base64
import json
import queue
import threading
import time
import zlib
from pathlib import Path

import msgpack
import zenoh

try:  # the project's own strict decoder, where it is installed: a second opinion on every state
    from haptic_coop.network.wire import codec
except ImportError:
    codec = None


def states(payload: bytes, run_id: str):
    """(sender, step, values) of every state in one transport message: a state, or a batch of them."""
    parts = msgpack.unpackb(payload[1:]) if payload[:1] == b"\xc1" else [payload]  # 0xc1: a batch
    for part in parts:
        body, crc = part[:-4], int.from_bytes(part[-4:], "little")  # CRC-32 of the msgpack bytes
        if zlib.crc32(body) != crc:
            raise ValueError("bad CRC-32")
        fields = msgpack.unpackb(body)
        if fields[0] == 2:  # [2, run_id, sender, step, x_O [m], ẋ_O [m/s], send_ns [ns]]
            _, run, sender, step, x, v, _ = fields
            values = [x, v]
        elif fields[0] == 3:  # [3, run_id, sender, step, [2 floats per receiver], send_ns [ns]]
            _, run, sender, step, values, _ = fields
        else:
            raise ValueError(f"wire version {fields[0]!r}")  # a receiver takes no other version
        if run != run_id:
            raise ValueError(f"a state of run {run!r}")
        if codec is not None:  # must read the same (version 3: pair 0 of the vector)
            m = codec.decode_state(part, None if fields[0] == 2 else 0)
            if repr((m.sender, m.step, m.x_copy, m.v_copy)) != repr((sender, step, *values[:2])):
                raise ValueError(f"haptic_coop's codec reads {m}")
        yield sender, step, values


def show(seen: dict[int, list], missed: dict[int, int]) -> None:
    """Per peer: the newest step, its state, and how many states never came."""
    for sender, rows in sorted(seen.items()):
        step, *values = rows[-1]
        state = f"x_O {values[0]:+.6f} m  ẋ_O {values[1]:+.6f} m/s" if len(values) == 2 else values
        print(f"peer {sender}: step {step}  {state}  missed {missed[sender]}", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description="follow the state messages of a haptic-coop run")
    p.add_argument("run_id")
    p.add_argument("endpoint", help="the orchestrator's, e.g. tcp/127.0.0.1:7447 (several: comma-separated)")
    p.add_argument("credentials", help="the run's credentials (user:password), or in security.mode tls observer.json")
    p.add_argument("--mode", choices=["client", "peer"], default="client")
    p.add_argument("--timeout", type=float, default=60.0, help="stop after this many seconds")
    p.add_argument("--json", metavar="FILE", help="write what it saw: per sender a list of [step, x, v]")
    args = p.parse_args()

    secret = Path(args.credentials).read_text()
    conf = zenoh.Config()
    # client: one link, to the orchestrator's session, which relays the states (either topology);
    # peer: a link to every peer the orchestrator's gossip names too, the states straight from them.
    conf.insert_json5("mode", json.dumps(args.mode))
    conf.insert_json5("connect/endpoints", json.dumps(args.endpoint.replace(" ", "").split(",")))
    conf.insert_json5("listen/endpoints", "[]")  # it only dials
    conf.insert_json5("scouting/multicast/enabled", "false")
    if secret.lstrip().startswith("{"):  # security.mode tls: the run's observer.json, a certificate of its own
        ident = json.loads(secret)  # the run's authority, the observer's certificate and key (PEM)
        pem = {k: base64.b64encode(v.encode()).decode() for k, v in ident.items() if isinstance(v, str)}
        tls = {"root_ca_certificate_base64": pem["ca_certificate"], "enable_mtls": True}
        tls |= {"connect_certificate_base64": pem["certificate"], "connect_private_key_base64": pem["private_key"]}
        tls["verify_name_on_connect"] = False  # identity is the certificate's name, not its address
        conf.insert_json5("transport/link/tls", json.dumps(tls))  # and the endpoint is a tls/ one
    else:  # usrpwd: admitted as the run's own processes are; it listens nowhere, so it needs no dictionary_file
        user, _, password = secret.strip().partition(":")
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))

    inbox: queue.SimpleQueue = queue.SimpleQueue()  # Zenoh's threads only queue (a slow one holds the run back)
    over = threading.Event()
    seen: dict[int, list] = {}  # sender -> [[step, x, v], …] in arrival order
    missed: dict[int, int] = {}  # sender -> steps never received, counted from step 0 (even a late joiner)
    rejected = 0
    with zenoh.open(conf) as session:  # ZError "Unable to connect": a wrong endpoint or credentials file
        session.declare_subscriber(f"haptic/{args.run_id}/svo/*", lambda s: inbox.put(s.payload.to_bytes()))
        session.declare_subscriber(f"haptic/{args.run_id}/ctl/exit", lambda s: over.set())
        print(f"following run {args.run_id} via {args.endpoint}", flush=True)
        end, shown = time.monotonic() + args.timeout, time.monotonic()
        while time.monotonic() < end:
            if over.is_set():  # the run is over; each subscriber's callback has a thread of its own,
                end = min(end, time.monotonic() + 0.5)  # so states sent before ctl/exit may still come
            try:
                for sender, step, values in states(inbox.get(timeout=0.1), args.run_id):
                    rows = seen.setdefault(sender, [])
                    expected = rows[-1][0] + 1 if rows else 0
                    if step < expected:  # never, over one reliable link: said and counted all the same
                        raise ValueError(f"peer {sender}: step {step} after step {expected - 1}")
                    missed[sender] = missed.get(sender, 0) + step - expected
                    rows.append([step, *values])
            except queue.Empty:
                pass
            except Exception as exc:  # anything malformed: said and counted, never kept
                rejected += 1
                print(f"rejected a message: {exc}", flush=True)
            if time.monotonic() - shown > 0.5:
                shown = time.monotonic()
                show(seen, missed)
    show(seen, missed)
    print(f"end ({'ctl/exit' if over.is_set() else 'timeout'}): missed {missed}, rejected {rejected}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"states": seen, "missed": missed, "rejected": rejected, "exit": over.is_set()}, f)


if __name__ == "__main__":
    main()
