"""A few seeds of the nemesis campaign (benchmarks/bench_nemesis.py) on every change: real runs under
random faults, every invariant checked (an honest exit status, nothing collected lost, nothing left
behind, no hang). The 200-seed campaign and its figures: docs/faults.md.

Two seeds, short ones (the suite's budget): an orchestrator SIGKILLed 0.9 s into a run of four
netns peers (seed 2, as root: its peers must leave their namespaces and its secrets go; the slow
link it also draws would come later; without root it draws other faults), and two interrupts as a run ends
(seed 118, the first campaign's violation: a signal as the run ended lost everything). The other
faults have tests of their own (a forger: test_run_trust.py; a full disk: test_run_disk.py; a
partition: test_run_hosts.py; kills and pauses: test_run_faults.py, test_run_stall.py).
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parent.parent
SEEDS = [2, 118]  # 118: the first campaign's violation (a signal as the run ended); 67 is its netns twin


def _bench():
    spec = importlib.util.spec_from_file_location("bench_nemesis", ROOT / "benchmarks" / "bench_nemesis.py")
    assert spec is not None and spec.loader is not None
    module = sys.modules.setdefault(spec.name, importlib.util.module_from_spec(spec))  # dataclasses look it up
    spec.loader.exec_module(module)
    return module


def test_a_few_seeds_of_the_campaign_violate_nothing(tmp_path):
    bench = _bench()
    lines: list[str] = []
    res = bench.campaign(SEEDS, tmp_path, echo=lines.append)
    assert res["seeds"] == len(SEEDS)
    assert sum(res["faults_injected"].values()) >= len(SEEDS), "\n".join(lines)  # the faults did land
    assert res["violations"] == dict.fromkeys(bench.INVARIANTS, 0), "\n".join(lines)


def test_a_trial_is_a_function_of_its_seed():
    bench = _bench()
    a = bench.draw(17, netns_ok=True, root=True)
    assert a == bench.draw(17, netns_ok=True, root=True)
    assert a != bench.draw(18, netns_ok=True, root=True)
    kinds = {f.kind for s in range(60) for f in bench.draw(s, netns_ok=False, root=False).faults}
    assert kinds and not kinds & {*bench.NETNS_ONLY, *bench.ROOT_ONLY}  # only what this machine can do


def test_the_docs_tables_are_the_campaigns_recorded_result():
    """docs/faults.md shows what benchmarks/results/nemesis.json holds (``--tables``), and that
    campaign names the code it ran."""
    bench = _bench()
    res = json.loads((ROOT / "benchmarks" / "results" / "nemesis.json").read_text())
    assert bench.markdown(res) in (ROOT / "docs" / "faults.md").read_text()
    assert res["seeds"] == len(res["records"]) and res["code"] and not res["code"].endswith("-dirty")
    assert f"code {res['code'][:7]}" in (ROOT / "docs" / "faults.md").read_text()
