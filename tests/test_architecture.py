"""The layering the folders promise, checked on every module's imports (lazy ones inside functions too).

* network/ never imports peer/ or orchestrator/; peer/ never imports orchestrator/.
* pure layers (peer/model, network/shim, network/wire, orchestrator/analysis, orchestrator/config)
  import no sockets, Zenoh, processes or the impure layers; the model reads no clock and no file.
* nothing imports the CLI (orchestrator/cli) but the CLI itself and ``python -m orchestrator``;
  the orchestrator never imports the peer's process (it speaks network.wire.control).
* no function is over 60 lines (its docstring aside) unless its docstring says why ("Long because"); no class
  creates attributes outside ``__init__``.
* the folders are one package, ``haptic_coop``: every import of them says so (``haptic_coop.peer…``,
  never a bare ``peer``), and pyproject.toml installs every one of their packages.

The rules name modules by folder (``peer.process``); an import of ``haptic_coop.peer.process``
is checked as ``peer.process``.
"""

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("peer", "network", "orchestrator", "configs")
TOP = "haptic_coop"
IMPURE = {
    "zenoh",
    "socket",
    "subprocess",
    "psutil",
    "network.transport",
    "peer.process",
    "orchestrator.engine",
    "orchestrator.report",
    "orchestrator.cli",
}
# folder -> module prefixes it must not import
RULES = {
    "network": {"peer", "orchestrator"},
    "peer": {"orchestrator"},
    "peer/model": {
        *("network", "peer.process", "peer.device", "zenoh", "socket", "time", "os", "threading", "msgpack"),
        "subprocess",
    },
    "network/shim": IMPURE,
    "network/wire": IMPURE,
    "orchestrator/config": IMPURE,
    "orchestrator/analysis": IMPURE,
    "orchestrator/report": IMPURE - {"orchestrator.report"},
    "orchestrator": {"peer.process"},
}
CLI_ENTRY = {"orchestrator/__main__.py"}
MAX_FUNCTION_LINES = 60


def _modules(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def _raw_imports(path: Path) -> set[str]:
    """Every module name imported by ``path``, absolute (``haptic_coop.…``), lazy imports included."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = ".".join((TOP, *path.relative_to(ROOT).parent.parts))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module != "__future__":
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(parts + ([base] if base else []))
            names.add(base)
            names |= {f"{base}.{a.name}" for a in node.names}
    return names


def _imports(path: Path) -> set[str]:
    """The names of :func:`_raw_imports`, the project's own by folder (``haptic_coop.peer.x`` → ``peer.x``)."""
    return {n.removeprefix(TOP + ".") for n in _raw_imports(path)}


def _hits(names: set[str], forbidden: set[str]) -> set[str]:
    return {n for n in names for f in forbidden if n == f or n.startswith(f + ".")}


@pytest.mark.parametrize("folder", sorted(RULES))
def test_layers(folder):
    for path in _modules(folder):
        bad = _hits(_imports(path), RULES[folder])
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_nothing_imports_the_cli():
    for path in [p for pkg in (*PACKAGES, "benchmarks") for p in _modules(pkg)]:  # tests may inspect the parser
        rel = str(path.relative_to(ROOT))
        if rel.startswith("orchestrator/cli/") or rel in CLI_ENTRY:
            continue
        assert not _hits(_imports(path), {"orchestrator.cli"}), f"{rel} imports the CLI"


def test_the_folders_are_imported_as_one_package():
    """A bare ``import peer`` would load a second copy of a module (or another distribution's ``peer``)."""
    for path in [p for pkg in (*PACKAGES, "benchmarks", "tests") for p in _modules(pkg)]:
        bare = {n for n in _raw_imports(path) for pkg in PACKAGES if n == pkg or n.startswith(pkg + ".")}
        assert not bare, f"{path.relative_to(ROOT)} imports {sorted(bare)} (say haptic_coop.…)"


def test_pyproject_installs_every_package():
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    folders = {TOP} | {
        ".".join((TOP, *init.parent.relative_to(ROOT).parts))
        for pkg in PACKAGES
        for init in (ROOT / pkg).rglob("__init__.py")
    }
    assert set(setup["packages"]) == folders
    assert setup["package-dir"] == {TOP: "."}
    view = ROOT / ".ci" / "mypy_path" / TOP  # mypy's view of the package (pyproject.toml's [tool.mypy])
    assert {p.name: p.resolve() for p in view.iterdir()} == {
        n: (ROOT / n).resolve() for n in ("__init__.py", *PACKAGES)
    }


def test_the_checker_sees_lazy_and_relative_imports(tmp_path):
    src = ROOT / "orchestrator" / "analysis" / "_probe_for_test.py"
    src.write_text("def f():\n    from ..engine import run\n    import zenoh\n")
    try:
        assert _hits(_imports(src), RULES["orchestrator/analysis"]) == {
            "orchestrator.engine",
            "orchestrator.engine.run",
            "zenoh",
        }
    finally:
        src.unlink()


def _docstring_lines(fn) -> int:
    """The lines of ``fn``'s docstring: a numpy-style Parameters/Returns block is not code."""
    first = fn.body[0] if fn.body else None
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        return first.end_lineno - first.lineno + 1
    return 0


def _functions(tree):
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


@pytest.mark.parametrize("package", [*PACKAGES, "benchmarks"])
def test_functions_are_short_or_say_why(package):
    for path in _modules(package):
        for fn in _functions(ast.parse(path.read_text(encoding="utf-8"))):
            length = fn.end_lineno - fn.lineno + 1 - _docstring_lines(fn)
            why = "Long because" in (ast.get_docstring(fn) or "")
            assert length <= MAX_FUNCTION_LINES or why, (
                f"{path.relative_to(ROOT)}:{fn.lineno} {fn.name}: {length} lines"
            )


def _self_assignments(fn) -> set[str]:
    out = set()
    for node in ast.walk(fn):
        targets = (
            node.targets
            if isinstance(node, ast.Assign)
            else [node.target]
            if isinstance(node, (ast.AnnAssign, ast.AugAssign))
            else []
        )
        for t in targets:
            for e in ast.walk(t):
                if isinstance(e, ast.Attribute) and isinstance(e.value, ast.Name) and e.value.id == "self":
                    out.add(e.attr)
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_attributes_are_created_in_init(package):
    for path in _modules(package):
        for cls in [n for n in ast.walk(ast.parse(path.read_text(encoding="utf-8"))) if isinstance(n, ast.ClassDef)]:
            methods = [f for f in cls.body if isinstance(f, ast.FunctionDef)]
            declared = {
                t.target.id for t in cls.body if isinstance(t, ast.AnnAssign) and isinstance(t.target, ast.Name)
            }
            declared |= {
                n.id for t in cls.body if isinstance(t, ast.Assign) for n in t.targets if isinstance(n, ast.Name)
            }
            declared |= set().union(*(_self_assignments(f) for f in methods if f.name == "__init__"))
            late = set().union(*(_self_assignments(f) for f in methods if f.name != "__init__")) - declared
            assert not late, f"{path.relative_to(ROOT)} {cls.name} creates {sorted(late)} outside __init__"
