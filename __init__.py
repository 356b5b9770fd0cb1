"""haptic_coop: networked haptic cooperation over Eclipse Zenoh.

Several users, each at a haptic device, push one shared virtual object (SVO); every user site
holds its own copy, and coordination couplers pull the copies together (``traditional``: each
copy to every other; ``averaged``: each once, to the average of the others).

The Python API (units: m, m/s, N, kg, N/m, s, ms; users numbered from 0)::

    import haptic_coop as hc

    cfg = hc.load_config("three_users_avg", {"svo.mass_kg": 0.1})  # a shipped config, validated
    res = hc.simulate(cfg)                       # the reference model, in this process
    res.positions_final_m, res.delta_final_m      # (N,) x_O [m]; Δ [m]
    res.trace["x_copy_0_m"]                       # (n_steps+1,) columns named as in trace.csv
    run = hc.run(cfg, clock="lockstep")          # N real peer processes over Zenoh
    b = hc.stability(cfg, "svo.mass_kg")         # the exact minimum stable m_O [kg]: b.value
    sw = hc.sweep(cfg, {"users.count": [2, 3, 4]}, boundary="svo.mass_kg", jobs=2)
    sw.to_pandas()                                # with pandas installed

Every result's ``summary`` is the JSON the command line prints for the same config
(docs/outputs.md). Where ``orchestrator run`` would exit non-zero, :func:`run` raises a
:class:`RunFailed` (or :class:`Interrupted`) carrying the result. docs/api.py is a worked example.

The repository's root is this package: its folders install as ``haptic_coop.peer`` (one user
site: the pure model and the peer process), ``haptic_coop.network`` (the netem-like shim, the
wire, the Zenoh transport), ``haptic_coop.orchestrator`` (configs, analysis, the run engine,
reports, the command line, this API) and ``haptic_coop.configs`` (the shipped configs).
Names are imported on first use, so ``import haptic_coop`` costs milliseconds.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# name -> the module that defines it (imported on first use: PEP 562)
_API = "haptic_coop.orchestrator.api"
_EXPORTS = {
    "load_config": f"{_API}.config",
    "Config": "haptic_coop.orchestrator.config.schema",
    "ConfigError": "haptic_coop.orchestrator.config.errors",
    "shipped_configs": "haptic_coop.orchestrator.config.load",
    "simulate": f"{_API}.simulate",
    "run": f"{_API}.run",
    "stability": f"{_API}.stability",
    "sweep": f"{_API}.sweep",
    "Result": f"{_API}.results",
    "Boundary": f"{_API}.results",
    "SweepResult": f"{_API}.results",
    "RunFailed": f"{_API}.errors",
    "RunNotMade": f"{_API}.errors",
    "PeerFailed": f"{_API}.errors",
    "DegradedRun": f"{_API}.errors",
    "InvalidResult": f"{_API}.errors",
    "WriteFailed": f"{_API}.errors",
    "Interrupted": f"{_API}.errors",
    "UnstableConfig": f"{_API}.errors",
}

__all__ = [  # _EXPORTS' names and __version__ (tests/test_api.py checks the two agree)
    "Boundary",
    "Config",
    "ConfigError",
    "DegradedRun",
    "Interrupted",
    "InvalidResult",
    "PeerFailed",
    "Result",
    "RunFailed",
    "RunNotMade",
    "SweepResult",
    "UnstableConfig",
    "WriteFailed",
    "__version__",
    "load_config",
    "run",
    "shipped_configs",
    "simulate",
    "stability",
    "sweep",
]

if TYPE_CHECKING:
    from haptic_coop.orchestrator.api.config import load_config
    from haptic_coop.orchestrator.api.errors import (
        DegradedRun,
        Interrupted,
        InvalidResult,
        PeerFailed,
        RunFailed,
        RunNotMade,
        UnstableConfig,
        WriteFailed,
    )
    from haptic_coop.orchestrator.api.results import Boundary, Result, SweepResult
    from haptic_coop.orchestrator.api.run import run
    from haptic_coop.orchestrator.api.simulate import simulate
    from haptic_coop.orchestrator.api.stability import stability
    from haptic_coop.orchestrator.api.sweep import sweep
    from haptic_coop.orchestrator.config.errors import ConfigError
    from haptic_coop.orchestrator.config.load import shipped_configs
    from haptic_coop.orchestrator.config.schema import Config

    __version__: str


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from importlib import metadata

        try:
            value: Any = metadata.version("haptic-coop")
        except metadata.PackageNotFoundError:  # a bare checkout, not installed
            value = "unknown"
    elif name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    else:
        raise AttributeError(f"module 'haptic_coop' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return list(__all__)
