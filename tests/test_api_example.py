"""docs/api_example.py runs as a user runs it, and every number it prints through the API equals the
command line's ``--json`` for the same config, and the paper's Table I where the paper gives one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from haptic_coop.orchestrator.analysis.paper import PAPER

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def example(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("api_example")
    env = {**os.environ, "HAPTIC_COOP_EXAMPLE_OUT": str(out), "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "api_example.py")], cwd=out, env=env, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "boundary_vs_n.png").stat().st_size > 10_000
    return json.loads((out / "api_example.json").read_text())


def _json(cli, *args) -> dict:
    proc = cli(*args, "--json")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_table_i_is_the_clis_and_the_papers(example, reproduced, cli, tmp_path):
    table1 = reproduced["table1"]  # what `orchestrator reproduce` prints (tests/test_reproduce.py)
    for scheme, name in (("traditional", "three_users_trad"), ("averaged", "three_users_avg")):
        ours = example["table1"][scheme]
        assert ours["min_mass_kg"] == table1[scheme]["min_mass_kg"] == PAPER["table1"][scheme]["min_mass_kg"]
        assert ours["exact_min_mass_kg"] == _json(cli, "stability", f"{name}.yaml", "--vary", "svo.mass_kg")["boundary"]
        settled = _json(
            cli, "simulate", f"{name}.yaml", "--set", f"svo.mass_kg={ours['min_mass_kg']}",
            "--set", f"duration_s={ours['settle_s']}", "--no-plots", "--out", tmp_path / name,
        )  # fmt: skip
        assert ours["positions_final_m"] == settled["positions_final_m"]
        assert ours["delta_final_m"] == settled["delta_final_m"]
        for x, paper in zip(ours["positions_final_m"], PAPER["table1"][scheme]["positions_final_m"], strict=True):
            assert abs(x - paper) <= 1e-4


def test_the_boundary_against_n_is_scales(example, cli):
    ns = example["boundary_vs_n"]["n"]
    scaled = _json(cli, "scale", "scaling.yaml", "--n", ",".join(map(str, ns)), "--schemes", "traditional,averaged")
    for scheme in ("traditional", "averaged"):
        assert example["boundary_vs_n"][scheme] == [r["min_mass_kg"] for r in scaled["rows"] if r["scheme"] == scheme]
    # the README's figures: the averaged copy mass does not grow with N, the traditional one does
    avg = [m / n for m, n in zip(example["boundary_vs_n"]["averaged"], ns, strict=True)]
    trad = [m / n for m, n in zip(example["boundary_vs_n"]["traditional"], ns, strict=True)]
    assert all(b <= a for a, b in zip(avg, avg[1:], strict=False))
    assert all(b > a for a, b in zip(trad, trad[1:], strict=False))
