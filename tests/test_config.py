"""Config loading and validation: one-line errors naming the key path, through the API and the real CLI."""

import copy
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from haptic_coop.orchestrator.config import ConfigError, apply_override, load, parse_override, resolved, validate

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "configs/three_users_avg.yaml").read_text())


def mutated(edit):
    raw = copy.deepcopy(BASE)
    edit(raw)
    return raw


# ---------------------------------------------------------------- the API


def test_paper_configs_load_and_resolve():
    for name in ("three_users_avg", "three_users_trad"):
        cfg = resolved(load(ROOT / f"configs/{name}.yaml"))
        assert [u["force_n"] for u in cfg["users"]] == [5.0, -10.0, 5.0]
        assert cfg["svo"]["mass_kg"] == 0.15 and cfg["network"]["delay_ms"] == 1.0


def test_user_pattern_expands_for_any_n():
    for n in range(2, 9):
        users = resolved(load(ROOT / "configs/three_users_avg.yaml", [f"users={{count: {n}}}"]))["users"]
        assert len(users) == n
        assert sum(u["force_n"] for u in users) == pytest.approx(0.0, abs=1e-12)
        assert users[0]["force_n"] == 5.0 and users[0]["x0_m"] == -0.15


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda r: r["svo"].__setitem__("mass_kg", -1), "svo.mass_kg: must be > 0, got -1"),
        (lambda r: r["svo"].__setitem__("mass_kg", 0), "svo.mass_kg: must be > 0, got 0"),
        (lambda r: r["svo"].__setitem__("mass_kg", True), "svo.mass_kg: must be a number, got True"),
        (lambda r: r.__setitem__("sheme", "averaged"), "sheme: unknown key"),
        (lambda r: r.pop("users"), "users: missing required key"),
        (lambda r: r.__setitem__("users", [{"force_n": 1}]), "users: need at least 2 users, got 1"),
        (lambda r: r["network"].__setitem__("loss", 101), "network.loss: must be <= 100, got 101"),
        (lambda r: r["network"].__setitem__("links", [{"src": 5, "dst": 0}]), "network.links[0].src: must be < 3"),
        (lambda r: r.__setitem__("duration_s", 1e-6), "duration_s: must give at least one step"),
        (lambda r: r["users"][1].__setitem__("device", {"mass_kg": 0}), "users[1].device.mass_kg: must be > 0"),
        (lambda r: r.__setitem__("svo", [1]), "svo: must be a mapping of keys, got list [1]"),
        (lambda r: r.__setitem__(5, 5), "(top level): keys must be strings"),
    ],
)
def test_error_messages_name_the_key_path(edit, message):
    with pytest.raises(ConfigError) as err:
        validate(mutated(edit))
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


def test_overrides():
    raw = copy.deepcopy(BASE)
    apply_override(raw, "svo.mass_kg=0.2")
    apply_override(raw, "users[1].force_n=-7")
    apply_override(raw, "network.gemodel={p: 1, r: 50}")
    cfg = resolved(validate(raw))
    assert cfg["svo"]["mass_kg"] == 0.2 and cfg["users"][1]["force_n"] == -7
    assert cfg["network"]["gemodel"]["p"] == 1
    assert parse_override("users[-1].x0_m=0.1") == (["users", -1, "x0_m"], 0.1)
    for bad in ("svo.mass_kg", "=1", "svo..mass_kg=1", "svo.=1", "users[a].force_n=1", "svo.mass_kg]=1"):
        with pytest.raises(ConfigError):
            parse_override(bad)


# ---------------------------------------------------------------- property: only ConfigError

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20,
)
KEYS = [
    "name",
    "scheme",
    "duration_s",
    "rate_hz",
    "svo",
    "coordination",
    "device",
    "coupling",
    "network",
    "zenoh",
    "users",
    "integrator",
    "clock",
    "mass_kg",
    "count",
    "force_n",
    "links",
    "src",
    "dst",
    "delay_ms",
]
config_like = st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=6), json_values, max_size=8)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(config_like, json_values))
def test_validate_raises_only_config_error(raw):
    try:
        validate(raw)
    except ConfigError as err:
        assert "\n" not in str(err)


@settings(max_examples=150, deadline=None)
@given(
    key=st.sampled_from(["svo", "coordination", "network", "device", "coupling"]),
    sub=st.sampled_from(KEYS),
    value=json_values,
)
def test_mutated_valid_config_raises_only_config_error(key, sub, value):
    raw = copy.deepcopy(BASE)
    raw[key][sub] = value
    try:
        validate(raw)
    except ConfigError as err:
        assert "\n" not in str(err)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=60))
def test_any_yaml_text_raises_only_config_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("cfg") / "c.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        load(path)
    except ConfigError as err:
        assert "\n" not in str(err)


def test_self_referencing_yaml(tmp_path):
    path = tmp_path / "loop.yaml"
    path.write_text("users: &a [*a, *a]\n")
    with pytest.raises(ConfigError):
        load(path)


# ---------------------------------------------------------------- the real CLI: exit 2, one line, no traceback


def _write(tmp_path, text, name="bad.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def _base_with(**sections):
    raw = copy.deepcopy(BASE)
    for key, value in sections.items():
        raw[key] = value
    return yaml.safe_dump(raw)


CLI_CASES = {
    "missing users": lambda t: [_write(t, yaml.safe_dump({k: v for k, v in BASE.items() if k != "users"}))],
    "users not a list": lambda t: [_write(t, _base_with(users="abc"))],
    "one user": lambda t: [_write(t, _base_with(users=[{"force_n": 1}]))],
    "count 1": lambda t: [_write(t, _base_with(users={"count": 1}))],
    "count not integer": lambda t: [_write(t, _base_with(users={"count": 2.5}))],
    "user without force": lambda t: [_write(t, _base_with(users=[{"x0_m": 0}, {"force_n": 1}]))],
    "user force a string": lambda t: [_write(t, _base_with(users=[{"force_n": "five"}, {"force_n": 1}]))],
    "negative svo mass": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mass_kg=-1"],
    "zero svo mass": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mass_kg=0"],
    "zero device mass": lambda t: ["configs/three_users_avg.yaml", "--set", "device.mass_kg=0"],
    "mass as word": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mass_kg=heavy"],
    "mass yes": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mass_kg=yes"],
    "mass nan": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mass_kg=.nan"],
    "typo top level": lambda t: ["configs/three_users_avg.yaml", "--set", "sheme=averaged"],
    "typo nested": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mas_kg=0.1"],
    "unknown scheme": lambda t: ["configs/three_users_avg.yaml", "--set", "scheme=central"],
    "loss over 100": lambda t: ["configs/three_users_avg.yaml", "--set", "network.loss=150"],
    "negative delay": lambda t: ["configs/three_users_avg.yaml", "--set", "network.delay_ms=-1"],
    "bad jitter distribution": lambda t: ["configs/three_users_avg.yaml", "--set", "network.jitter_distribution=gauss"],
    "loss and gemodel": lambda t: [
        "configs/three_users_avg.yaml",
        "--set",
        "network.loss=1",
        "--set",
        "network.gemodel={p: 1}",
    ],
    "link to missing user": lambda t: ["configs/three_users_avg.yaml", "--set", "network.links=[{src: 0, dst: 7}]"],
    "schedule ends first": lambda t: [
        "configs/three_users_avg.yaml",
        "--set",
        "network.schedule=[{start_s: 2, end_s: 1}]",
    ],
    "zero duration": lambda t: ["configs/three_users_avg.yaml", "--set", "duration_s=0"],
    "bad integrator": lambda t: ["configs/three_users_avg.yaml", "--set", "integrator=rk4"],
    "not YAML": lambda t: [_write(t, "svo: [unclosed\n  mass: {")],
    "binary file": lambda t: [str((lambda p: (p.write_bytes(b"\xff\xfe\x00\x01"), p)[1])(t / "bin.yaml"))],
    "empty file": lambda t: [_write(t, "")],
    "YAML list": lambda t: [_write(t, "- 1\n- 2\n")],
    "missing path": lambda t: [str(t / "nope.yaml")],
    "directory": lambda t: [str(t)],
    "--set without =": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mass_kg"],
    "--set empty key": lambda t: ["configs/three_users_avg.yaml", "--set", "=3"],
    "--set double dot": lambda t: ["configs/three_users_avg.yaml", "--set", "svo..mass_kg=1"],
    "--set bad list index": lambda t: ["configs/three_users_avg.yaml", "--set", "users[9].force_n=1"],
    "--set index not integer": lambda t: ["configs/three_users_avg.yaml", "--set", "users[x].force_n=1"],
    "--set into a number": lambda t: ["configs/three_users_avg.yaml", "--set", "svo.mass_kg.x=1"],
    "self-referencing anchor": lambda t: [_write(t, "users: &a [*a]\n")],
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_cli_bad_input_exits_2_with_one_line(tmp_path, case, cli):
    args = CLI_CASES[case](tmp_path)
    proc = cli("simulate", *args, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("orchestrator simulate: error: ")
    assert proc.stdout == ""


def test_a_partial_per_user_override_keeps_the_other_defaults():
    """users[i].device / .coupling may set one key: the other comes from the config-wide section
    (a resolved config holds it as null; it was once read as the value and the run crashed)."""
    from haptic_coop.peer.model.params import site_params

    cfg = resolved(
        load(
            ROOT / "configs/three_users_avg.yaml", ["users[1].device={mass_kg: 0.9}", "users[2].coupling={damping: 7}"]
        )
    )
    p1, p2 = site_params(cfg, 1), site_params(cfg, 2)
    assert (p1.device_mass, p1.device_damping) == (0.9, cfg["device"]["damping"])
    assert (p2.coupling_stiffness, p2.coupling_damping) == (cfg["coupling"]["stiffness"], 7.0)
