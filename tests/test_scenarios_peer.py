"""The peer's own update code (peer.process.loops.Site, real Inboxes, no Zenoh) against the reference, bit for bit.

Every site of a config is a :class:`Site` with its :class:`Inbox`; a site's published state
goes straight into every other inbox, and the sites are stepped in lockstep (each update of
each site once every state it needs is in, as run_lockstep does). This runs the peer's
membership logic (prepare, slow_update, the lean update, joins, leaves, a dead peer) for
every force kind, hands and membership changes, and compares every recorded column with
:func:`orchestrator.analysis.reference.simulate`, both backends.
"""

from __future__ import annotations

import numpy as np
import pytest

from haptic_coop.network.shim.inbox import Inbox
from haptic_coop.network.wire.control import SITE_COLUMNS, STREAM_COLUMNS, parse_spool
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import resolved, validate
from haptic_coop.peer.model.membership import membership
from haptic_coop.peer.model.params import initial_state
from haptic_coop.peer.model.params import n_steps as config_steps
from haptic_coop.peer.process.loops import Site
from haptic_coop.peer.process.recorder import Recorder, RowSink


def emulate(cfg: dict, die: dict[int, int] | None = None):
    """Run every site of ``cfg`` as a lockstep peer would; ``die``: {site: last step it publishes}.

    A survivor blocked on a dead site is told it is gone (as ctl/gone would) and drops it
    from the step its own rule gives. Returns the recorders and {(survivor, dead): step}."""
    die = die or {}
    n, n_steps = len(cfg["users"]), config_steps(cfg)
    mem = membership(cfg)
    sites: list[Site] = []
    frames: list[list[bytes]] = [[] for _ in range(n)]  # every row a site's recorder flushed
    for i in range(n):
        init = initial_state(cfg, i)
        inbox = Inbox(
            "run",
            i,
            n,
            cfg["network"],
            cfg["rate_hz"],
            n_steps,
            initial=(init[2], init[3]),
            first_steps={s: mem.joins[s] for s in range(n) if mem.late(s)},
        )
        rec = Recorder(n_steps, n, i, init if mem.has_state(i, 0) else None, RowSink(None, frames[i].append))
        sites.append(Site(run_id="run", index=i, cfg=cfg, inbox=inbox, recorder=rec, publish=None, lockstep=True))

    def publisher(i):
        def put(payload: bytes) -> None:
            for j, other in enumerate(sites):
                if j != i:
                    other.inbox.deliver_all(payload, 0)  # a state, or a batch of them

        return put

    for i, site in enumerate(sites):
        site._publish = publisher(i)
        if mem.has_state(i, 0):
            site.publish(0, 0)
    told: set[tuple[int, int]] = set()
    done = [False] * n
    for k in range(1, n_steps + 1):
        for i, site in enumerate(sites):
            if done[i] or (i in die and k > die[i]):
                continue
            slow = False
            while True:
                if k >= site.next_event:
                    slow = True
                    site.prepare(k)
                    if site.finished:
                        break
                missing = site.inbox.missing(k)
                if missing:  # a peer sends what its outbox holds before it waits (pipelining, d >= 2)
                    for other in sites:
                        other.flush_states()
                    missing = site.inbox.missing(k)
                if not missing:
                    break
                dead = [j for j in missing if j in die and (i, j) not in told]
                assert dead, f"site {i} blocked at step {k} on {missing}"
                for j in dead:
                    told.add((i, j))
                    site.on_gone(j)
            if site.finished:
                site.leave()
                done[i] = True
                continue
            (site.slow_update if slow else site.update)(k, 0)
    for site in sites:
        site.rec.flush()
    drops = {(i, j): f for i, s in enumerate(sites) for j, f in s.dropped.items()}
    return [recorded(frames[i], n, i, n_steps) for i in range(n)], drops


def recorded(frames: list[bytes], n: int, index: int, n_steps: int) -> dict[str, np.ndarray]:
    """A site's rows 0 … n_steps as its recorder handed them over (rows never handed over: no state)."""
    chunks = parse_spool(b"".join(frames), n, index)
    out = {}
    for name, dtype, _ in STREAM_COLUMNS:
        got = np.concatenate([c.arrays[name] for c in chunks])
        shape = (n_steps + 1, n) if name == "used_step" else (n_steps + 1,)
        full = (
            np.full(shape, np.nan) if dtype == "f8" else np.full(shape, -1 if name == "used_step" else 0, dtype=dtype)
        )
        full[: len(got)] = got
        out[name] = full
    return out


def compare(cfg, recorders, drops, alive_until: dict[int, int] | None = None):
    """Every recorded column equals the reference's (NaN where neither has a state), both backends."""
    alive_until = alive_until or {}
    for backend in ("floats", "arrays"):
        ref = simulate(cfg, drops=drops, backend=backend)
        for name in (*SITE_COLUMNS, "used_step"):
            want = getattr(ref, name)
            for i, rec in enumerate(recorders):
                rows = alive_until.get(i, ref.n_steps) + 1
                got = rec[name][:rows]
                assert np.array_equal(got, want[:rows, i], equal_nan=True), (backend, name, i)
    return ref


BASE = {"duration_s": 1.0, "network": {"delay_ms": 1.0}}


def cfg_of(users, **top):
    return resolved(validate({**BASE, **top, "users": users}))


FORCE_KINDS = [
    {"kind": "constant", "force_n": 4.0},
    {"kind": "step", "at_s": 0.25, "before_n": 1.0, "after_n": -3.0},
    {"kind": "ramp", "start_s": 0.1, "end_s": 0.6, "from_n": 0.0, "to_n": 6.0},
    {"kind": "sine", "offset_n": 0.5, "amplitude_n": 3.0, "frequency_hz": 4.0, "phase_deg": 30.0},
    {"kind": "chirp", "amplitude_n": 2.0, "f0_hz": 1.0, "f1_hz": 20.0, "duration_s": 0.7},
    {"kind": "table", "t_s": [0.0, 0.2, 0.5, 0.55], "force_n": [0.0, 4.0, -2.0, 1.0]},
]


@pytest.mark.parametrize("scheme", ["averaged", "traditional"])
def test_every_force_kind_and_a_hand(scheme):
    users = [{"force": f, "x0_m": -0.1 + 0.03 * i} for i, f in enumerate(FORCE_KINDS)]
    users.append(
        {
            "hand": {
                "stiffness": 150.0,
                "damping": 4.0,
                "target": {"kind": "sine", "amplitude_m": 0.05, "frequency_hz": 2.0},
            },
            "x0_m": 0.1,
        }
    )
    cfg = cfg_of(users, scheme=scheme, svo={"mass_kg": 1.0})
    recorders, drops = emulate(cfg)
    assert drops == {}
    ref = compare(cfg, recorders, drops)
    assert np.all(np.isfinite(ref.x_copy)) and np.ptp(ref.f_human[1:, 3]) > 5.0  # the sine did push


@pytest.mark.parametrize(
    "network",
    [
        {"delay_ms": 1.0},
        {"delay_ms": 3.0, "jitter_ms": 2.0, "loss": 10.0, "seed": 5},
    ],
    ids=["one step", "jitter and loss"],
)
def test_join_and_leave(network):
    users = [
        {"force_n": 3.0, "x0_m": -0.1},
        {"hand": {"stiffness": 200.0, "damping": 3.0, "target": {"kind": "constant", "position_m": 0.05}}},
        {"force": {"kind": "step", "at_s": 0.5, "before_n": -2.0, "after_n": 2.0}, "join_s": 0.3, "leave_s": 0.8},
        {"force_n": -1.0, "x0_m": 0.1, "leave_s": 0.6},
        {"force_n": -1.0, "join_s": 0.7},
    ]
    cfg = cfg_of(users, network=network, svo={"mass_kg": 0.6})
    recorders, drops = emulate(cfg)
    ref = compare(cfg, recorders, drops)
    live = ref.live
    assert not live[299, 2] and live[300, 2] and live[800, 2] and not live[801, 2]
    assert live[600, 3] and not live[601, 3] and live[1000, 4] and not live[699, 4]
    # the joiner's copy starts at the mean of the copies of users 0, 1 and 3 (present from the
    # start, so always held) as usable at its join, its device at its x0_m (0) at rest
    used = ref.used_step[300, 2]
    x = [ref.x_copy[max(used[j], 0), j] for j in (0, 1, 3)]
    v = [ref.v_copy[max(used[j], 0), j] for j in (0, 1, 3)]
    assert ref.x_copy[300, 2] == (x[0] + x[1] + x[2]) / 3 and ref.v_copy[300, 2] == (v[0] + v[1] + v[2]) / 3
    assert ref.x_device[300, 2] == 0.0 and ref.v_device[300, 2] == 0.0


def test_alone_then_joined():
    """Two users, one leaves: the other goes on alone (no coordination); a third joins later."""
    users = [
        {"force_n": 1.0},
        {"force_n": -1.0, "leave_s": 0.3},
        {"force_n": -1.0, "join_s": 0.6},
    ]
    cfg = cfg_of(users, scheme="traditional")
    recorders, drops = emulate(cfg)
    ref = compare(cfg, recorders, drops)
    alone = slice(301, 601)  # updates 301 … 600 (from 0.3 s to 0.6 s): user 0 is the only one left
    assert np.all(ref.f_coordination[alone, 0] == 0.0) and ref.f_coordination[300, 0] != 0.0
    assert ref.live[300, 1] and not ref.live[301, 1] and ref.live[600, 2] and not ref.live[599, 2]
    assert np.any(ref.f_coordination[650:, 0] != 0.0)


@pytest.mark.parametrize("delay_ms, extra", [(1.0, {}), (3.0, {"jitter_ms": 2.0, "loss": 10.0, "seed": 2})])
def test_a_dead_peer_is_dropped_where_its_states_end(delay_ms, extra):
    """A lockstep survivor runs every step that has the dead peer's states, none after: the
    reference with those leaves is the run, bit for bit; with one-step links every survivor
    drops it at the same step, last published + 2."""
    users = [{"force_n": 5.0, "x0_m": -0.15}, {"force_n": -10.0, "x0_m": 0.15}, {"force_n": 5.0, "x0_m": -0.15}]
    cfg = cfg_of(users, network={"delay_ms": delay_ms, **extra})
    last = 437
    recorders, drops = emulate(cfg, die={1: last})
    assert set(drops) == {(0, 1), (2, 1)}
    if not extra:
        assert drops == {(0, 1): last + 2, (2, 1): last + 2}
    ref = compare(cfg, recorders, drops, alive_until={1: last})
    for survivor in (0, 2):
        f = drops[(survivor, 1)]
        assert np.all(ref.used_step[f:, survivor, 1] == -1)  # never coupled to it again: no ghost
        assert ref.used_step[f - 1, survivor, 1] >= 0 or extra  # ... but up to then, to its real states
