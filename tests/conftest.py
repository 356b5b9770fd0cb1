"""Shared fixtures: the command line as a user runs it (``python -m haptic_coop.orchestrator``), the repo's paths."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


class Cli:
    """Runs ``python -m haptic_coop.orchestrator ARGS`` (the interpreter running the tests, so no console
    script beside it is needed) and returns the CompletedProcess (text stdout and stderr)."""

    def __init__(self, cwd: Path):
        self.cwd = cwd

    def __call__(self, *args: str, cwd: Path | None = None, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "haptic_coop.orchestrator", *map(str, args)],
            capture_output=True,
            text=True,
            cwd=cwd or self.cwd,
            timeout=timeout,
            **kw,
        )


@pytest.fixture(scope="session")
def reproduced() -> dict:
    """``reproduce()``: every number of the paper's Tables I-III from this model, computed once for
    the whole session (its grid searches and long settling runs take ~10 s)."""
    from haptic_coop.orchestrator.analysis.paper import reproduce

    return reproduce()


@pytest.fixture
def cli() -> Cli:
    """The orchestrator CLI in a subprocess, from the repository root."""
    return Cli(ROOT)


@pytest.fixture
def netlab():
    """``netlab(n)`` makes a lab of n network namespaces on one bridge (tests/_netlab.py); skips
    where they cannot be made (not root, no `ip`). Every lab is removed after the test, failed
    or not, and labs a crashed earlier run left behind are removed first."""
    import _netlab

    reason = _netlab.unavailable()
    if reason:
        pytest.skip(reason)
    _netlab.remove_stale()
    labs: list = []

    def make(n: int):
        lab = _netlab.Lab(n)
        labs.append(lab)  # before up(): a half-made lab is removed too
        lab.up()
        return lab

    try:
        yield make
    finally:
        for lab in labs:
            lab.down()
    for lab in labs:
        assert not lab.existing(), f"lab left behind: {lab.existing()}"
