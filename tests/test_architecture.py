"""Imports point one way: orchestrator -> peer, network; peer -> network; never back."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"peer": {"orchestrator"}, "network": {"orchestrator", "peer"}}
MODEL = ("peer/model/params.py", "peer/model/couplers.py", "peer/model/dynamics.py")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_import_points_back(package):
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = _imports(path) & FORBIDDEN[package]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("module", MODEL)
def test_the_model_knows_no_sockets_clocks_or_files(module):
    bad = _imports(ROOT / module) & {"zenoh", "socket", "time", "os", "threading", "network", "msgpack"}
    assert not bad, f"{module} imports {sorted(bad)}"
