"""The reference simulator against one peer's arithmetic: Python floats, site by site, bit for bit."""

import numpy as np
import pytest

from haptic_coop.orchestrator.analysis.reference import scheduled_used_steps, simulate
from haptic_coop.orchestrator.config import load, resolved
from haptic_coop.peer.model.couplers import neighbour_mean
from haptic_coop.peer.model.dynamics import SiteState, step
from haptic_coop.peer.model.params import initial_state, site_params
from haptic_coop.peer.model.profiles import drive


def peer_by_peer(cfg, used_step):
    """Each site stepped alone with floats, the way a peer process calls the model."""
    n = len(cfg["users"])
    rows = used_step.shape[0]
    params = [site_params(cfg, i) for i in range(n)]
    drives = [drive(u, cfg["rate_hz"])[0] for u in cfg["users"]]
    states = [[SiteState(*initial_state(cfg, i)) for i in range(n)]]
    for k in range(1, rows):
        new = []
        for i in range(n):
            others = [j for j in range(n) if j != i]
            used = [max(int(used_step[k, i, j]), 0) for j in others]
            x_ref = neighbour_mean([states[u][j].x_copy for u, j in zip(used, others, strict=False)])
            v_ref = neighbour_mean([states[u][j].v_copy for u, j in zip(used, others, strict=False)])
            s, _ = step(params[i], states[k - 1][i], x_ref, v_ref, drives[i].value(k), cfg["integrator"])
            new.append(s)
        states.append(new)
    return np.array([[tuple(s) for s in row] for row in states])  # (rows, N, 4)


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("scheme", ["traditional", "averaged"])
@pytest.mark.parametrize("backend", ["floats", "arrays"])
def test_reference_equals_peer_floats(n, scheme, backend):
    cfg = resolved(
        load(
            "configs/three_users_avg.yaml",
            [f"users={{count: {n}}}", f"scheme={scheme}", "network.delay_ms=3", "duration_s=0.3", "svo.mass_kg=0.4"],
        )
    )
    used = scheduled_used_steps(cfg)
    trace = simulate(cfg, used, backend=backend)
    expected = peer_by_peer(cfg, used)
    got = np.stack([trace.x_device, trace.v_device, trace.x_copy, trace.v_copy], axis=-1)
    assert np.all(np.isfinite(got))
    assert np.max(np.abs(got - expected)) == 0.0


def test_irregular_used_steps_bit_exact():
    # A table that is not a constant delay exercises the general gather path.
    cfg = resolved(load("configs/three_users_trad.yaml", ["users={count: 4}", "duration_s=0.2", "svo.mass_kg=0.4"]))
    used = scheduled_used_steps(cfg)
    rng = np.random.default_rng(7)
    for k in range(1, used.shape[0]):
        used[k] = np.minimum(k - 1, np.maximum(-1, k - rng.integers(1, 6, size=used[k].shape)))
        np.fill_diagonal(used[k], -1)
    expected = peer_by_peer(cfg, used)
    for backend in ("floats", "arrays"):
        t = simulate(cfg, used, backend=backend)
        got = np.stack([t.x_device, t.v_device, t.x_copy, t.v_copy], axis=-1)
        assert np.max(np.abs(got - expected)) == 0.0


def test_two_users_schemes_identical():
    # N = 2: one neighbour, gain N-1 = 1: the schemes are the same law, bit for bit.
    runs = [
        simulate(resolved(load(f"configs/three_users_{s}.yaml", ["users={count: 2}", "duration_s=1"])))
        for s in ("trad", "avg")
    ]
    for name, a in runs[0].arrays().items():
        assert np.array_equal(a, runs[1].arrays()[name]), name
