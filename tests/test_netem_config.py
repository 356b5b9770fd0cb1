"""The ``network`` section's netem keys: defaults from the shim (one place), one-line errors naming the key path."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from haptic_coop.network.shim.schedule import (
    CONDITION_KEYS,
    DEFAULT_CONDITIONS,
    GEMODEL_DEFAULTS,
    LOSS_STATE_DEFAULTS,
    RATE_DEFAULTS,
    REORDER_DEFAULTS,
    SLOT_DEFAULTS,
    link_conditions,
)
from haptic_coop.orchestrator.config import ConfigError, resolved, validate

ROOT = Path(__file__).resolve().parents[1]
CLI = str(Path(sys.executable).with_name("orchestrator"))


def _net(network: dict) -> dict:
    return resolved(validate({"users": {"count": 3}, "network": network}))["network"]


def test_defaults_are_the_shims():
    net = _net({})
    assert {k: net[k] for k in CONDITION_KEYS} == DEFAULT_CONDITIONS
    full = _net(
        {
            "gemodel": {"p": 1.0},
            "loss": 0.0,
            "reorder": {"percent": 5.0},
            "rate": {"bits_per_s": 1e6},
            "slot": {"min_delay_ms": 1.0},
        }
    )
    for key, defaults in (("gemodel", GEMODEL_DEFAULTS), ("reorder", REORDER_DEFAULTS), ("rate", RATE_DEFAULTS)):
        assert {k: full[key][k] for k in defaults} == defaults, key
    assert {k: full["slot"][k] for k in SLOT_DEFAULTS if k != "min_delay_ms"} == {
        k: v for k, v in SLOT_DEFAULTS.items() if k != "min_delay_ms"
    }
    state = _net({"loss_state": {"p13": 1.0}})["loss_state"]
    assert {k: state[k] for k in LOSS_STATE_DEFAULTS} == LOSS_STATE_DEFAULTS
    # every schema key of a link override is a shim condition, and the other way round
    link = _net({"links": [{"src": 0, "dst": 1}]})["links"][0]
    assert set(link) - {"src", "dst"} == set(CONDITION_KEYS)


def test_resolved_network_round_trips_through_the_shim():
    net = _net(
        {
            "loss_state": {"p13": 2.0, "p14": 1.0},
            "duplicate": 5.0,
            "duplicate_correlation": 10.0,
            "corrupt": 1.0,
            "corrupt_correlation": 5.0,
            "limit": 50,
            "slot": {"distribution": "pareto", "delay_ms": 2.0, "jitter_ms": 1.0, "packets": 3},
            "links": [{"src": 0, "dst": 1, "rate": {"bits_per_s": 2e6, "cell_size": 48, "cell_overhead": 5}}],
        }
    )
    c = link_conditions(net, 0, 1)[0][2]
    assert c["rate"]["cell_size"] == 48 and c["loss_state"]["p14"] == 1.0 and c["slot"]["distribution"] == "pareto"


@pytest.mark.parametrize(
    "network, message",
    [
        ({"loss": 5, "loss_state": {"p13": 1}}, "network: set one loss model, not loss and loss_state"),
        ({"gemodel": {"p": 1}, "loss_state": {"p13": 1}}, "network: set one loss model, not gemodel and loss_state"),
        ({"loss_state": {"p13": 60, "p14": 50}}, "network.loss_state: p13 + p14 must be <= 100, got 110"),
        ({"loss_state": {"p13": 10, "p32": 95}}, "network.loss_state: p31 + p32 must be <= 100, got 185"),
        ({"loss_state": {"p31": 10}}, "network.loss_state.p13: missing required key"),
        ({"duplicate_correlation": 101}, "network.duplicate_correlation: must be <= 100, got 101"),
        ({"corrupt": -1}, "network.corrupt: must be >= 0, got -1"),
        ({"reorder": {"gap": 3}}, "network.reorder.percent: missing required key"),
        ({"reorder": {"percent": 10, "gap": -1}}, "network.reorder.gap: must be >= 0, got -1"),
        ({"reorder": {"percent": 10, "gapp": 2}}, "network.reorder.gapp: unknown key"),
        ({"rate": {"bits_per_s": 4}}, "network.rate: bits_per_s must be 0 (no rate) or >= 8"),
        ({"rate": {"bits_per_s": 1e6, "packet_overhead": -1000}}, "network.rate.packet_overhead: must be >= -"),
        ({"rate": {"bits_per_s": 1e6, "cell_size": 10, "cell_overhead": -11}}, "network.rate: cell_size + cell_"),
        ({"rate": {"bits_per_s": True}}, "network.rate.bits_per_s: must be a number"),
        ({"slot": {"min_delay_ms": 3, "max_delay_ms": 1}}, "network.slot: max_delay_ms must be >= min_delay_ms"),
        ({"slot": {"max_delay_ms": 1}}, "network.slot: min_delay_ms is required with max_delay_ms"),
        ({"slot": {"distribution": "normal", "delay_ms": 1}}, "network.slot: the distribution form needs"),
        ({"slot": {"min_delay_ms": 1, "distribution": "normal"}}, "network.slot: give min_delay_ms"),
        ({"slot": {"distribution": "uniform", "delay_ms": 1, "jitter_ms": 1}}, "network.slot.distribution: must be"),
        ({"slot": {"distribution": "normal", "delay_ms": 1, "jitter_ms": 0}}, "network.slot.jitter_ms: must be > 0"),
        ({"slot": {"min_delay_ms": 1, "packets": -1}}, "network.slot.packets: must be >= 0"),
        ({"limit": 1.5}, "network.limit: must be a number (integer)"),
        ({"jitter_correlation_mode": "smooth"}, "network.jitter_correlation_mode: must be one of"),
        ({"links": [{"src": 0, "dst": 1, "gemodel": {"p": 1}, "loss": 2}]}, "network.links[0]: set one loss model"),
        ({"schedule": [{"start_s": 1, "rate": {"bits_per_s": 1e6, "x": 1}}]}, "network.schedule[0].rate.x: unknown"),
    ],
)
def test_bad_network_input_is_one_line_naming_the_key(network, message):
    with pytest.raises(ConfigError) as err:
        validate({"users": {"count": 3}, "network": network})
    assert str(err.value).startswith(message), str(err.value)
    assert "\n" not in str(err.value)


def test_cli_exits_2_with_one_line():
    proc = subprocess.run(
        [CLI, "simulate", "configs/three_users_avg.yaml", "--set", "network.slot={min_delay_ms: 2, max_delay_ms: 1}"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("orchestrator simulate: error: network.slot: max_delay_ms"), lines
