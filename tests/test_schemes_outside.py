"""A researcher's own scheme: the skyhook example of docs/schemes.md, taken from the page itself,
installed from a temporary folder (a package with an entry point, as pip leaves one) and named by
import path too. It runs as the built-in ones do: lockstep peers equal the reference bit for bit,
its probed state matrix steps as the simulator does, its eigenvalue boundary is the simulated one
within 1 %."""

from __future__ import annotations

import re

import numpy as np
import pytest
from _runhelp import assert_no_peer_left
from conftest import ROOT

from haptic_coop.orchestrator.analysis import stability as st
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import ConfigError, load, resolved
from haptic_coop.orchestrator.config.variant import variant
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.params import n_steps

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def _example() -> str:
    """The code block that follows ``<!-- skyhook -->`` in docs/schemes.md."""
    page = (ROOT / "docs" / "schemes.md").read_text(encoding="utf-8")
    match = re.search(r"<!-- skyhook -->\n```python\n(.*?)```", page, re.S)
    assert match, "docs/schemes.md has no skyhook example"
    return match.group(1)


@pytest.fixture
def installed(tmp_path, monkeypatch):
    """lab_schemes (the example) in a folder on the path of this process and of the peers it
    starts, with a dist-info declaring it in the entry point group: what `pip install` leaves."""
    pkg = tmp_path / "lab_schemes"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "skyhook.py").write_text(_example())
    info = tmp_path / "lab_schemes-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-schemes\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[{schemes.ENTRY_POINTS}]\nskyhook = lab_schemes.skyhook:SCHEME\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.setattr(schemes, "_installed", None)  # the registry looks again (it caches per process)
    monkeypatch.setattr(schemes, "_loaded", {})
    yield tmp_path


def _cfg(scheme: str, *sets: str) -> dict:
    return resolved(load(ROOT / "configs/scaling.yaml", [f"scheme={scheme}", *sets]))


def test_an_installed_scheme_is_found_by_name_and_by_path(installed):
    assert schemes.names()[-1] == "skyhook" and schemes.names()[: len(schemes.BUILT_IN)] == tuple(schemes.BUILT_IN)
    by_name, by_path = schemes.get("skyhook"), schemes.get("lab_schemes.skyhook:SCHEME")
    assert by_name is by_path and by_name.description.startswith("the averaged spring")
    assert _cfg("skyhook")["scheme"] == "skyhook"


def test_a_scheme_that_is_not_one_is_one_line(installed):
    with pytest.raises(ConfigError, match=r"^scheme: 'lab_schemes:skyhook' is not a scheme: it has no description"):
        _cfg("lab_schemes:skyhook")
    with pytest.raises(ConfigError, match=r"^scheme: 'lab_other:X': cannot import lab_other"):
        _cfg("lab_other:X")


def _state(trace, k: int, lags: int) -> np.ndarray:
    parts = [trace.x_device[k], trace.v_device[k], trace.x_copy[k], trace.v_copy[k]]
    for lag in range(1, lags):
        parts += [trace.x_copy[k - lag], trace.v_copy[k - lag]]
    return np.concatenate(parts)


def test_its_probed_matrix_steps_as_the_simulator(installed):
    cfg = _cfg("skyhook", "users={count: 4}", "network.delay_ms=3", "duration_s=0.1", "svo.mass_kg=0.6")
    assert not hasattr(schemes.get("skyhook"), "linear_model")  # the analysis derives it
    a, lags, trace = st.state_matrix(cfg), int(st.link_delay_steps(cfg).max()), simulate(cfg)
    for k in range(lags + 2, n_steps(cfg)):
        e_now = _state(trace, k, lags) - _state(trace, k - 1, lags)
        e_next = _state(trace, k + 1, lags) - _state(trace, k, lags)
        assert np.allclose(a @ e_now, e_next, rtol=1e-9, atol=1e-15)
    # it is not the averaged scheme under another name: the damper to the ground moves the spectrum
    assert st.spectral_radius(cfg) != st.spectral_radius(variant(cfg, {"scheme": "averaged"}))


def test_its_eigen_boundary_is_the_simulated_one_within_1_percent(installed):
    cfg = _cfg("skyhook", "users={count: 4}", "network.delay_ms=3")
    b = st.boundary(cfg, "svo.mass_kg")
    assert b.value is not None
    assert st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 1.01}), duration_s=10)
    assert not st.simulate_stable(variant(cfg, {"svo.mass_kg": b.value * 0.99}), duration_s=10)


@pytest.mark.processes
@pytest.mark.parametrize("name", ["skyhook", "lab_schemes.skyhook:SCHEME"])
def test_lockstep_peers_running_it_are_the_reference_bit_for_bit(installed, name):
    from haptic_coop.orchestrator.engine.run import execute

    sets = ["network.delay_ms=3", "network.jitter_ms=2", "network.loss=15", "network.seed=5"]
    cfg = _cfg(name, "clock=lockstep", "duration_s=0.6", *sets)
    res = execute(cfg, join_timeout_s=30)
    s = res.summary
    assert s["error"] is None and s["reference_max_error_m"] == 0.0 and s["replay_max_error_m"] == 0.0, s["error"]
    assert np.array_equal(res.trace.x_copy, simulate(cfg).x_copy)
    assert_no_peer_left(s)


def test_scale_takes_it_by_name_by_path_and_by_default(installed):
    from haptic_coop.orchestrator.analysis import scaling

    assert scaling.parse_schemes("averaged,lab_schemes.skyhook:SCHEME") == ["averaged", "lab_schemes.skyhook:SCHEME"]
    assert scaling.parse_schemes(None) == [*schemes.BUILT_IN, "skyhook"]
    with pytest.raises(ConfigError, match=r"^--schemes: 'lab_other:X': cannot import lab_other"):
        scaling.parse_schemes("averaged,lab_other:X")
