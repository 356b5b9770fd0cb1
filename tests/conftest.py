"""Shared fixtures: the command line run as a user runs it (``python -m orchestrator``), the repo's paths."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


class Cli:
    """Runs ``python -m orchestrator ARGS`` (the interpreter running the tests, so no console
    script beside it is needed) and returns the CompletedProcess (text stdout and stderr)."""

    def __init__(self, cwd: Path):
        self.cwd = cwd

    def __call__(self, *args: str, cwd: Path | None = None, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "orchestrator", *map(str, args)],
            capture_output=True,
            text=True,
            cwd=cwd or self.cwd,
            timeout=timeout,
            **kw,
        )


@pytest.fixture
def cli() -> Cli:
    """The orchestrator CLI in a subprocess, from the repository root."""
    return Cli(ROOT)
