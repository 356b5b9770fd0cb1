"""Baselines beside every speed figure: what N naive processes over the same Zenoh transport do.

    python benchmarks/bench_baseline.py lockstep --n 3 [--steps 5000] [--delay-ms 1] [--pairs 3]
    python benchmarks/bench_baseline.py pipelining --n 3 --delay-ms 5 [--steps 5000] [--pairs 3]
    python benchmarks/bench_baseline.py runtime --n 3 [--steps 5000] [--pairs 3]
    python benchmarks/bench_baseline.py overhead --n 3 [--busy-us 10,20,35] [--steps 5000] [--pairs 3]
    python benchmarks/bench_baseline.py hot --n 3 [--steps 5000] [--pairs 3]
    python benchmarks/bench_baseline.py realtime --n 3 [--duration 5] [--pairs 3]
    python benchmarks/bench_baseline.py capacity --n 2,3,4,6,8 [--duration 3] [--pairs 3]
    ... [--json FILE]

Each mode alternates the baseline (A) and the project (B) run by run, A B A B …, and
reports every pair's ratio B/A and their median, with the hypervisor's CPU steal during
each run (/proc/stat): on a shared VM absolute speeds drift, ratios measured in the same
minutes do not.

Baselines (no orchestrator, no shim, no recording; N processes, started with
multiprocessing's spawn):

* naive lockstep: a full Zenoh mesh on 127.0.0.1 (peer mode, each listens and connects to
  every other), publishers with the project's QoS (express, REAL_TIME, reliable, BLOCK,
  remote only), the project's state message (network.wire.codec.encode_state, ~40 bytes),
  a FIFO subscriber drained with recv(); update k waits for every neighbour's state k−d
  (d = the delay in steps), then publishes its own.
* naive realtime: the same mesh, absolute 1 kHz deadlines (sleep until 200 µs before the
  deadline, then spin), each tick drains the FIFO with try_recv and publishes.
* floor: N bare 1 kHz loops (the same sleep-then-spin), no network at all.

The project: ``orchestrator.engine.run.execute`` of configs/scaling.yaml with N users. Its
speed is the peers' own (steps over each peer's wall_s); CPU per step is each peer
process's CPU time (psutil, sampled from outside over the peer's own loop span) over its
steps. Lockstep speed ratio: project steps/s ÷ naive steps/s (≥ 0.9 is the aim at N = 3);
CPU ratio: project CPU/step ÷ naive CPU/step; realtime: project miss rate ÷ floor miss rate.
``pipelining`` alternates the project with d = 1 step (A) and with ``--delay-ms`` (B): a peer
that runs ahead of its inputs and batches its puts should be ≥ 2× as fast at d = 5.
``runtime`` alternates the project with Zenoh's default runtimes in every peer (A) and with
network.transport.SITE_RUNTIME (B), the peers' default; the naive processes use SITE_RUNTIME
too, so that every baseline runs on the transport the peers run on.
``overhead`` alternates the naive lockstep (A) with itself plus ``--busy-us`` µs of Python per
update, before its put (B): the speed a loop loses per µs of its own per-step work, the scale
on which the project's lockstep ratio reads (docs/distributed.md, "Where the lockstep time goes").
``hot`` alternates the naive process's Python (A) with the project's lockstep update (B), N of
each in this one process, states handed over in lists, no transport: the Python each adds to a
step with warm caches (µs per process-step, and B − A).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import socket
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from haptic_coop.orchestrator.engine.host import cpu_ticks, steal_between

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "scaling.yaml"
SPIN_NS = 200_000
PERIOD_NS = 1_000_000
RUN = "bench"


# ---------------------------------------------------------------- shared


def free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def wait_until(deadline_ns: int) -> int:
    """Sleep until SPIN_NS before ``deadline_ns`` (monotonic), spin the rest; returns the time work starts."""
    remaining = deadline_ns - time.monotonic_ns()
    if remaining > SPIN_NS:
        time.sleep((remaining - SPIN_NS) * 1e-9)
    now = time.monotonic_ns()
    while now < deadline_ns:
        time.sleep(0)
        now = time.monotonic_ns()
    return now


def _mesh(index: int, ports: list[int]):
    """The naive peer's Zenoh session, FIFO subscriber and publisher, as the project configures them."""
    from haptic_coop.network.transport import use_site_runtime

    use_site_runtime()  # the same transport as a peer's (before this process's first session)
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{ports[index]}"]))
    conf.insert_json5(
        "connect/endpoints", json.dumps([f"tcp/127.0.0.1:{p}" for j, p in enumerate(ports) if j != index])
    )
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    sub = session.declare_subscriber(f"{RUN}/svo/*", zenoh.handlers.FifoChannel(1 << 16))
    pub = session.declare_publisher(
        f"{RUN}/svo/{index}",
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        allowed_destination=zenoh.Locality.REMOTE,
    )
    token = session.liveliness().declare_token(f"{RUN}/alive/{index}")
    return session, sub, pub, token


def _await_mesh(session, sub, pub, index: int, n: int, barrier) -> None:
    """Publish a hello (a state of step 0) every 20 ms until every other process's has arrived
    and all have passed the barrier together: every publisher now reaches every subscriber (no
    first state lost). The hellos go on until the barrier, or one that heard everyone first
    would fall silent before the slower ones heard it."""
    import threading

    from haptic_coop.network.wire.codec import decode_state, encode_state

    passed = threading.Event()

    def hello() -> None:
        while not passed.is_set():
            pub.put(encode_state(RUN, index, 0, 0.0, 0.0, time.time_ns()))
            passed.wait(0.02)

    sender = threading.Thread(target=hello, daemon=True)
    sender.start()
    heard: set[int] = set()
    deadline = time.monotonic() + 60
    while len(heard) < n - 1 and time.monotonic() < deadline:
        sample = sub.handler.try_recv()
        if sample is None:
            time.sleep(0.002)
            continue
        heard.add(decode_state(sample.payload.to_bytes()).sender)
    barrier.wait(timeout=120)
    passed.set()
    sender.join()
    time.sleep(0.2)  # the last hellos of the slower ones arrive; step 0 is what they say anyway


# ---------------------------------------------------------------- the naive processes


def naive_lockstep_proc(index: int, ports: list[int], steps: int, delay: int, busy_us: float, barrier, out) -> None:
    """``busy_us``: Python work [µs] added to every update before its put (the ``overhead`` mode)."""
    from haptic_coop.network.wire.codec import decode_state, encode_state

    n = len(ports)
    busy_ns, clock = int(busy_us * 1000), time.perf_counter_ns
    session, sub, pub, _token = _mesh(index, ports)
    _await_mesh(session, sub, pub, index, n, barrier)
    newest = {j: -1 for j in range(n) if j != index}
    recv = sub.handler.recv  # states decoded as a peer decodes them (the codec's CRC trailer checked)
    x = v = 0.0
    cpu0, t0 = time.process_time(), time.monotonic()
    for m in range(delay):  # states 0 … d-1 are needed before update d
        pub.put(encode_state(RUN, index, m, x, v, time.time_ns()))
    for k in range(delay, steps + delay):
        need = k - delay
        for j in newest:
            while newest[j] < need:
                msg = decode_state(recv().payload.to_bytes())
                newest[msg.sender] = max(newest[msg.sender], msg.step)
        if busy_ns:
            end = clock() + busy_ns
            while clock() < end:
                x = x + 0.0
        x, v = x + 1e-3 * v, v - 1e-3 * x  # a token update
        pub.put(encode_state(RUN, index, k, x, v, time.time_ns()))
    out.put({"index": index, "wall_s": time.monotonic() - t0, "cpu_s": time.process_time() - cpu0, "steps": steps})
    time.sleep(0.5)  # the last states are still on their way to slower peers
    session.close()


def naive_realtime_proc(index: int, ports: list[int], duration_s: float, barrier, out) -> None:
    from haptic_coop.network.wire.codec import decode_state, encode_state

    n = len(ports)
    session, sub, pub, _token = _mesh(index, ports)
    _await_mesh(session, sub, pub, index, n, barrier)
    try_recv, unpack = sub.handler.try_recv, decode_state
    steps = int(duration_s * 1000)
    lateness = np.zeros(steps, dtype=np.int64)
    x = v = 0.0
    start = (time.monotonic_ns() // PERIOD_NS + 50) * PERIOD_NS
    cpu0 = time.process_time()
    for k in range(steps):
        deadline = start + k * PERIOD_NS
        lateness[k] = wait_until(deadline) - deadline
        sample = try_recv()
        while sample is not None:
            unpack(sample.payload.to_bytes())
            sample = try_recv()
        x, v = x + 1e-3 * v, v - 1e-3 * x
        pub.put(encode_state(RUN, index, k, x, v, time.time_ns()))
    out.put({"index": index, "cpu_s": time.process_time() - cpu0, "steps": steps, "lateness_ns": lateness.tolist()})
    time.sleep(0.3)
    session.close()


def floor_proc(index: int, n: int, duration_s: float, barrier, out) -> None:
    steps = int(duration_s * 1000)
    lateness = np.zeros(steps, dtype=np.int64)
    barrier.wait(timeout=60)
    start = (time.monotonic_ns() // PERIOD_NS + 50) * PERIOD_NS
    for k in range(steps):
        deadline = start + k * PERIOD_NS
        lateness[k] = wait_until(deadline) - deadline
    out.put({"index": index, "steps": steps, "lateness_ns": lateness.tolist()})


def run_procs(n: int, target: Callable, args: tuple) -> list[dict]:
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=target, args=(i, *args, barrier, out)) for i in range(n)]
    for p in procs:
        p.start()
    results = [out.get(timeout=600) for _ in procs]
    for p in procs:
        p.join(30)
        if p.is_alive():
            p.kill()
    return sorted(results, key=lambda r: r["index"])


def miss_stats(results: list[dict]) -> dict[str, float]:
    late = np.concatenate([np.asarray(r["lateness_ns"]) for r in results])
    return {"miss_rate": float(np.mean(late > PERIOD_NS)), "lateness_us_p99": float(np.percentile(late, 99) / 1e3)}


# ---------------------------------------------------------------- the project


def bench_config(n: int, clock: str, duration_s: float, delay_ms: float = 1.0) -> dict:
    """configs/scaling.yaml with N users, resolved; its SVO mass raised where N makes it unstable."""
    from haptic_coop.orchestrator.analysis import stability
    from haptic_coop.orchestrator.config import load, resolved
    from haptic_coop.orchestrator.config.variant import variant
    from haptic_coop.orchestrator.engine.scale import SAFE_MASS_FACTOR

    cfg = resolved(
        load(CONFIG, [f"users.count={n}", f"clock={clock}", f"duration_s={duration_s}", f"network.delay_ms={delay_ms}"])
    )
    if not stability.is_stable(cfg):  # 0.15 kg is unstable from N = 8 (averaged): a run of infinities says less
        cfg = variant(cfg, {"svo.mass_kg": SAFE_MASS_FACTOR * stability.boundary(cfg, "svo.mass_kg").value})
    return cfg


def project_run(n: int, clock: str, duration_s: float, delay_ms: float = 1.0) -> dict[str, Any]:
    """One run of N real peers; speed from the peers' own wall_s, CPU per step from psutil samples."""
    from haptic_coop.orchestrator.engine.run import execute
    from haptic_coop.orchestrator.engine.scale import CpuSampler, peer_cpu

    cfg = bench_config(n, clock, duration_s, delay_ms)
    with CpuSampler(interval_s=0.05) as sampler:
        res = execute(cfg, join_timeout_s=120)
    s = res.summary
    if s["error"]:
        raise RuntimeError(f"project run failed: {s['error']}")
    walls = [r.stats["wall_s"] for r in res.results if r is not None]
    cpu = peer_cpu(res.results, sampler)  # fractions of a core over each loop's span
    steps = s["steps"]
    out = {
        "steps": steps,
        "steps_per_s": steps / max(walls),
        "wall_s": max(walls),
        "reference_max_error_m": s.get("reference_max_error_m"),
        "miss_rate": s.get("deadline_miss_rate"),
    }
    if cpu:
        out["cpu_per_step_us"] = float(np.mean(cpu)) * max(walls) / steps * 1e6
    return out


def hot_sites(n: int, steps: int, spool_dir: str) -> float:
    """The project's lockstep update without a transport, in this process: N sites (the peer's
    Site, Inbox and Recorder, rows to a spool file) hand their states over in lists, each step
    as run_lockstep takes it (inputs delivered and checked, update, work time, flush) [µs per site-step]."""
    from haptic_coop.network.shim.inbox import Inbox
    from haptic_coop.network.wire.timebase import now_ns
    from haptic_coop.peer.model.params import initial_state
    from haptic_coop.peer.process.loops import Site
    from haptic_coop.peer.process.recorder import Recorder, RowSink

    cfg = bench_config(n, "lockstep", steps / 1000.0)
    queues: list[list[bytes]] = [[] for _ in range(n)]

    def to_the_others(i: int) -> Callable[[bytes], None]:
        def put(payload: bytes) -> None:
            for j in range(n):
                if j != i:
                    queues[j].append(payload)

        return put

    sites = []
    for i in range(n):
        init = initial_state(cfg, i)
        inbox = Inbox(RUN, i, n, cfg["network"], cfg["rate_hz"], steps, initial=(init[2], init[3]))
        rec = Recorder(steps, n, i, init, RowSink(f"{spool_dir}/{i}.spool", None))
        sites.append(
            Site(run_id=RUN, index=i, cfg=cfg, inbox=inbox, recorder=rec, publish=to_the_others(i), lockstep=True)
        )
    for site in sites:
        site.publish(0, 0)
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        for i, site in enumerate(sites):
            for payload in queues[i]:
                site.received += site.inbox.deliver_all(payload, 0)[0]
            queues[i].clear()
            if site.inbox.missing(k):
                raise RuntimeError(f"site {i} lacks an input of step {k}")
            t = now_ns()
            if k >= site.next_event:
                site.prepare(k)
                site.slow_update(k, t)
            else:
                site.update(k, t)
            rec = site.rec
            rec.work_ns[rec.slot(k)] = now_ns() - t
            if k >= rec.next_flush:
                rec.flush()
    return (time.perf_counter() - t0) / (steps * n) * 1e6


def hot_naive(n: int, steps: int) -> float:
    """The naive lockstep process's Python per step (its decodes, token update, encode), N of them
    in this process, states handed over in lists [µs per process-step]."""
    from haptic_coop.network.wire.codec import decode_state, encode_state

    queues: list[list[bytes]] = [[] for _ in range(n)]
    newest = [{j: -1 for j in range(n) if j != i} for i in range(n)]
    state = [(0.0, 0.0)] * n
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        for i in range(n):
            for payload in queues[i]:
                msg = decode_state(payload)
                newest[i][msg.sender] = max(newest[i][msg.sender], msg.step)
            queues[i].clear()
            x, v = state[i]
            x, v = state[i] = x + 1e-3 * v, v - 1e-3 * x
            payload = encode_state(RUN, i, k, x, v, time.time_ns())
            for j in range(n):
                if j != i:
                    queues[j].append(payload)
    return (time.perf_counter() - t0) / (steps * n) * 1e6


# ---------------------------------------------------------------- modes


def alternate(pairs: int, a: Callable[[], dict], b: Callable[[], dict], ratio: Callable[[dict, dict], dict]) -> dict:
    """A B A B …: every pair's measurements, the steal during each, the per-pair ratios and their medians."""
    rows = []
    for _ in range(pairs):
        t0 = cpu_ticks()
        ra = a()
        t1 = cpu_ticks()
        rb = b()
        t2 = cpu_ticks()
        rows.append(
            {
                "baseline": ra,
                "project": rb,
                "steal_baseline": steal_between(t0, t1),
                "steal_project": steal_between(t1, t2),
                "ratios": ratio(ra, rb),
            }
        )
    keys = rows[0]["ratios"].keys()
    medians = {k: statistics.median(r["ratios"][k] for r in rows if r["ratios"][k] is not None) for k in keys}
    steal = [x for r in rows for x in (r["steal_baseline"], r["steal_project"]) if x is not None]
    return {"pairs": rows, "median_ratios": medians, "steal_range": [min(steal), max(steal)] if steal else None}


def naive_lockstep(n: int, steps: int, delay: int, busy_us: float = 0.0) -> dict:
    """One naive lockstep run: steps/s (the slowest process's) and the mean CPU per step [µs]."""
    res = run_procs(n, naive_lockstep_proc, (free_ports(n), steps, delay, busy_us))
    wall = max(r["wall_s"] for r in res)
    return {"steps_per_s": steps / wall, "cpu_per_step_us": float(np.mean([r["cpu_s"] for r in res])) / steps * 1e6}


def speed_and_cpu(a: dict, b: dict) -> dict:
    return {
        "speed": b["steps_per_s"] / a["steps_per_s"],
        "cpu_per_step": b["cpu_per_step_us"] / a["cpu_per_step_us"] if "cpu_per_step_us" in b else None,
    }


def lockstep_mode(n: int, steps: int, delay_ms: float, pairs: int) -> dict:
    delay = max(1, round(delay_ms))
    return {
        "mode": "lockstep",
        "n": n,
        "steps": steps,
        "delay_steps": delay,
        **alternate(
            pairs,
            lambda: naive_lockstep(n, steps, delay),
            lambda: project_run(n, "lockstep", steps / 1000.0, delay_ms),
            speed_and_cpu,
        ),
    }


def overhead_mode(n: int, steps: int, busy_us: list[float], pairs: int) -> dict:
    """The naive lockstep (A) against itself with ``busy`` µs of Python added to every update
    before its put (B), for each value: the speed a loop loses to its own per-step work on this
    host (d = 1: every µs one process spends is a µs the others wait, or CPU they cannot have)."""
    curve = {}
    for busy in busy_us:
        curve[f"{busy:g}"] = alternate(
            pairs,
            lambda: naive_lockstep(n, steps, 1),
            lambda busy=busy: naive_lockstep(n, steps, 1, busy),
            speed_and_cpu,
        )
    steal = [x for c in curve.values() if c["steal_range"] for x in c["steal_range"]]
    return {
        "mode": "overhead",
        "n": n,
        "steps": steps,
        "busy_us": curve,
        "median_ratios": {f"{b}us": c["median_ratios"] for b, c in curve.items()},
        "steal_range": [min(steal), max(steal)] if steal else None,
    }


def pipelining_mode(n: int, steps: int, delay_ms: float, pairs: int) -> dict:
    """The project against itself: A = d = 1 step, B = the delay given (pipelined: run ahead, batched puts)."""

    def one_step() -> dict:
        return project_run(n, "lockstep", steps / 1000.0, 1.0)

    def delayed() -> dict:
        return project_run(n, "lockstep", steps / 1000.0, delay_ms)

    def ratio(a: dict, b: dict) -> dict:
        return {"speed_vs_d1": b["steps_per_s"] / a["steps_per_s"]}

    return {
        "mode": "pipelining",
        "n": n,
        "steps": steps,
        "delay_steps": max(1, round(delay_ms)),
        **alternate(pairs, one_step, delayed, ratio),
    }


# Zenoh's own defaults, spelled out (ZENOH_RUNTIME set to anything keeps a peer off SITE_RUNTIME).
ZENOH_DEFAULT_RUNTIME = "(rx: (worker_threads: 2))"


def runtime_mode(n: int, steps: int, pairs: int) -> dict:
    """The project against itself in lockstep: A = Zenoh's default runtimes in every peer, B = SITE_RUNTIME.
    (This process's own orchestrator session keeps whichever its first run had: it is idle while the peers step.)"""
    import os

    from haptic_coop.network.transport import RUNTIME_ENV

    def default_runtime() -> dict:
        os.environ[RUNTIME_ENV] = ZENOH_DEFAULT_RUNTIME
        try:
            return project_run(n, "lockstep", steps / 1000.0)
        finally:
            del os.environ[RUNTIME_ENV]

    def site_runtime() -> dict:
        return project_run(n, "lockstep", steps / 1000.0)

    return {"mode": "runtime", "n": n, "steps": steps, **alternate(pairs, default_runtime, site_runtime, speed_and_cpu)}


def hot_mode(n: int, steps: int, pairs: int) -> dict:
    """The naive loop's Python (A) against the project's lockstep update (B), both without a
    transport and in one process, caches warm: the work per step each adds to the transport's."""
    import tempfile

    def project() -> dict:
        with tempfile.TemporaryDirectory() as spool:
            return {"us_per_step": hot_sites(n, steps, spool)}

    def ratio(a: dict, b: dict) -> dict:
        return {"us_per_step": b["us_per_step"] / a["us_per_step"], "extra_us": b["us_per_step"] - a["us_per_step"]}

    return {
        "mode": "hot",
        "n": n,
        "steps": steps,
        **alternate(pairs, lambda: {"us_per_step": hot_naive(n, steps)}, project, ratio),
    }


def realtime_mode(n: int, duration_s: float, pairs: int) -> dict:
    def baseline() -> dict:
        floor = miss_stats(run_procs(n, floor_proc, (n, duration_s)))
        naive = run_procs(n, naive_realtime_proc, (free_ports(n), duration_s))
        cpu = float(np.mean([r["cpu_s"] / r["steps"] for r in naive])) * 1e6
        return {"floor": floor, "naive": {**miss_stats(naive), "cpu_per_step_us": cpu}}

    def project() -> dict:
        return project_run(n, "realtime", duration_s)

    def ratio(a: dict, b: dict) -> dict:
        floor = a["floor"]["miss_rate"]
        return {
            "miss_rate_vs_floor": (b["miss_rate"] or 0.0) / floor if floor else None,
            "miss_rate_minus_floor": (b["miss_rate"] or 0.0) - floor,
            "cpu_per_step_vs_naive": b["cpu_per_step_us"] / a["naive"]["cpu_per_step_us"]
            if "cpu_per_step_us" in b
            else None,
        }

    return {"mode": "realtime", "n": n, "duration_s": duration_s, **alternate(pairs, baseline, project, ratio)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=["lockstep", "pipelining", "runtime", "overhead", "hot", "realtime", "capacity"])
    ap.add_argument("--n", default="3", help="number of processes (capacity: a comma-separated list)")
    ap.add_argument("--steps", type=int, default=5000, help="lockstep: updates per run")
    ap.add_argument("--delay-ms", type=float, default=1.0, help="lockstep: the one-way delay (whole steps at 1 kHz)")
    ap.add_argument("--duration", type=float, default=5.0, help="realtime / capacity: seconds per run")
    ap.add_argument("--busy-us", default="10,20,35", help="overhead: µs of work added per update (comma-separated)")
    ap.add_argument("--pairs", type=int, default=3, help="A B pairs (≥ 3 for a median)")
    ap.add_argument("--json", help="write every measurement to this file")
    a = ap.parse_args()
    ns = [int(x) for x in a.n.split(",")]
    results = []
    for n in ns:
        if a.mode == "lockstep":
            r = lockstep_mode(n, a.steps, a.delay_ms, a.pairs)
        elif a.mode == "pipelining":
            r = pipelining_mode(n, a.steps, a.delay_ms, a.pairs)
        elif a.mode == "runtime":
            r = runtime_mode(n, a.steps, a.pairs)
        elif a.mode == "hot":
            r = hot_mode(n, a.steps, a.pairs)
        elif a.mode == "overhead":
            r = overhead_mode(n, a.steps, [float(x) for x in a.busy_us.split(",")], a.pairs)
        else:
            r = realtime_mode(n, a.duration, a.pairs)
        results.append(r)
        print(
            json.dumps(
                {"mode": r["mode"], "n": n, "median_ratios": r["median_ratios"], "steal_range": r["steal_range"]}
            ),
            flush=True,
        )
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
