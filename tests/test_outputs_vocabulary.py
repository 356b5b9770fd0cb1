"""One vocabulary: every command's --json, run the way a user runs it, uses the same key for the same
quantity (and the same value where the quantity is the same: a lockstep run equals the model bit
for bit), and every key it prints is in docs/outputs.md, so the documentation cannot fall behind."""

from __future__ import annotations

import json
import re
from concurrent.futures import ThreadPoolExecutor

import pytest
from conftest import ROOT

from haptic_coop.orchestrator.analysis.paper import json_shape

CFG = "configs/three_users_avg.yaml"
SHORT = ("--set", "duration_s=0.3")
WAVE = ("--set", "scheme=wave")  # a scheme's own outputs (wave: the energy ledger)
DOC = ROOT / "docs" / "outputs.md"
# Keys documented elsewhere, not descended into: the resolved config (configs/README.md).
OPAQUE = {"config"}
# Names the same quantities had before one vocabulary; none may come back.
ALIASES = {
    "final_x_copy_m",
    "final_delta_m",
    "x_copy_final_m",
    "final_positions_m",
    "positions_m",
    "delta_m",
    "n_steps",
    "stable_simulated",
    "pids",
    "case",
    "figure",
}


def documented() -> dict[str, list[tuple[str, ...]]]:
    """{section's first word (a command, or a file name): [key pattern as path segments]} from the doc's
    tables: the first cell of every row, in backticks; ``a.b`` nests, ``a[]`` is a list of objects."""
    sections: dict[str, list[tuple[str, ...]]] = {}
    current = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            current = line[3:].split()[0].rstrip(":")
            sections[current] = []
        elif current and (m := re.match(r"\| `([^`]+)` \|", line)):
            sections[current].append(tuple(m.group(1).split(".")))
    return sections


def paths(value, prefix: tuple[str, ...] = ()):
    """Every key path of a JSON value, as segments (a list of objects adds ``[]`` to its key, an empty
    list ``[?]``)."""
    if isinstance(value, dict):
        for key, v in value.items():
            here = (*prefix, key)
            if isinstance(v, list) and any(isinstance(x, dict) for x in v):
                here = (*prefix, key + "[]")
            elif v == []:  # an empty list: of objects or of values, the doc may say either
                here = (*prefix, key + "[?]")
            yield here
            if key in OPAQUE and not prefix:
                continue
            if isinstance(v, dict):
                yield from paths(v, here)
            elif isinstance(v, list):
                for x in v:
                    if isinstance(x, dict):
                        yield from paths(x, here)


def _segment(p: str, q: str) -> bool:
    """A key against a documented one: equal, or a placeholder for data (``<peer>``, ``<reason>``, ...);
    ``<varied key>`` stands for a config key, which is dotted (svo.mass_kg), and for nothing else."""
    if q == "<varied key>":
        return "." in p
    if p.endswith("[?]"):
        return q in (p[:-3], p[:-3] + "[]")
    return p == q or (q.startswith("<") and q.endswith(">"))


def matches(path: tuple[str, ...], pattern: tuple[str, ...]) -> bool:
    return len(path) == len(pattern) and all(_segment(p, q) for p, q in zip(path, pattern, strict=True))


def undocumented(section: str, output: dict, depth: int = 99) -> set[str]:
    patterns = documented()[section]
    return {".".join(p) for p in paths(output) if len(p) <= depth and not any(matches(p, q) for q in patterns)}


def test_the_doc_parses_into_every_command_and_file():
    sections = documented()
    commands = {"run", "simulate", "stability", "reproduce", "scale", "sweep", "compare", "plot", "config"}
    assert commands | {"trace.csv", "timing.npz"} <= set(sections)
    assert all(len(sections[c]) >= 1 for c in commands)
    assert ("peers[]", "pid") in sections["run"] and ("links[]", "pending") in sections["run"]


def test_trace_csv_columns_are_documented():
    from haptic_coop.orchestrator.report.traces import csv_header

    doc = {p[0] for p in documented()["trace.csv"]}
    assert {re.sub(r"_1(_|$)", r"_i\1", c) for c in csv_header(2) if not c.endswith("_0") and "_0_" not in c} == doc


def _json(cli, *args) -> dict:
    proc = cli(*args, "--json", timeout=120)
    assert proc.returncode == 0, (args, proc.stderr[-2000:])
    return json.loads(proc.stdout)


@pytest.mark.processes
def test_every_command_speaks_one_vocabulary(cli, tmp_path, reproduced):
    calls = {
        "run": ("run", CFG, "--clock", "lockstep", *SHORT, "--out", tmp_path / "run", "--no-plots"),
        "simulate": ("simulate", CFG, *SHORT, "--out", tmp_path / "sim", "--no-plots"),
        "run_wave": ("run", CFG, "--clock", "lockstep", *SHORT, *WAVE, "--out", tmp_path / "w", "--no-plots"),
        "simulate_wave": ("simulate", CFG, *SHORT, *WAVE, "--out", tmp_path / "ws", "--no-plots"),
        "stability": ("stability", CFG, "--vary", "svo.mass_kg"),
        "stability_delay": ("stability", CFG, "--vary", "network.delay_ms", "--set", "svo.mass_kg=0.08"),
        "scale": ("scale", "configs/scaling.yaml", "--n", "2,3", "--out", tmp_path / "scale"),
        "sweep_eigen": ("sweep", CFG, "--vary", "network.delay_ms=1,2", "--boundary", "svo.mass_kg"),
        "sweep_simulate": ("sweep", CFG, "--vary", "svo.mass_kg=0.15", "--method", "simulate", *SHORT),
        "sweep_lockstep": ("sweep", CFG, "--vary", "svo.mass_kg=0.15", "--method", "lockstep", *SHORT),
        "sweep_delays": ("sweep", CFG, "--delays", "1,2", "--out", tmp_path / "sweep"),
        "config": ("config", CFG),
    }
    # independent commands, two at a time (each is mostly its own interpreter starting)
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {name: pool.submit(_json, cli, *args) for name, args in calls.items()}
        out = {name: f.result() for name, f in futures.items()}
    # reproduce --json prints json_shape(reproduce()) (tests/test_reproduce.py): the session's, not a third run
    out["reproduce"] = json.loads(json.dumps(json_shape(reproduced)))
    out["plot"] = _json(cli, "plot", tmp_path / "sim", "--out", tmp_path / "plot")
    out["compare"] = _json(cli, "compare", tmp_path / "run", tmp_path / "sim")
    # every key of every output, nested ones too, is in the command's section of docs/outputs.md
    for name, result in out.items():
        depth = 1 if name == "config" else 99  # a config's own keys are configs/README.md's
        missing = undocumented(name.split("_")[0], result, depth)
        assert not missing, (name, missing)
    # summary.json is what run --json printed; simulate's is its output and the config
    assert json.loads((tmp_path / "run" / "summary.json").read_text()).keys() == out["run"].keys()
    assert json.loads((tmp_path / "sim" / "summary.json").read_text()).keys() == out["simulate"].keys() | {"config"}
    # no old name anywhere
    for name, result in out.items():
        if name != "config":
            assert not {re.sub(r"\[.?\]$", "", seg) for p in paths(result) for seg in p} & ALIASES, name

    # the same quantity under the same key, with the same value: lockstep = the model, bit for bit
    run, sim = out["run"], out["simulate"]
    rows = {r["path"]: r for r in out["compare"]["runs"]}
    cmp_run, cmp_sim = rows[str(tmp_path / "run")], rows[str(tmp_path / "sim")]
    same = [run, sim, out["sweep_simulate"]["rows"][0], out["sweep_lockstep"]["rows"][0], cmp_run, cmp_sim]
    for key in ("positions_final_m", "delta_final_m", "stable"):
        assert all(r[key] == run[key] for r in same), key
    assert run["delta_final_m"] > 0 and run["stable"] is True
    for key in ("steps", "n_users"):
        assert run[key] == sim[key] == cmp_run[key] == cmp_sim[key], key
    assert run["steps"] == 300 and run["n_users"] == 3
    assert out["stability"]["n_users"] == out["stability_delay"]["n_users"] == 3
    for key in ("spectral_radius", "delay_steps"):  # the exact verdict at the config point
        assert out["stability"][key] == sim[key] == out["sweep_simulate"]["rows"][0][key], key
    for scheme in ("traditional", "averaged"):
        assert len(out["reproduce"]["table1"][scheme]["positions_final_m"]) == 3
    assert {r["boundary_case"] for r in out["sweep_delays"]["rows"]} <= {"bounded", "stable_to_floor", "none_stable"}
    assert out["sweep_eigen"]["rows"][0]["boundary"] == out["stability"]["boundary"]  # the same exact boundary
    assert out["scale"]["name"] == "scaling" and out["config"]["name"] == sim["name"] == "three_users_avg"
