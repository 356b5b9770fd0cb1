"""The paper reproduced: Tables I-III from this model, beside the paper's, with the differences.

Searches at the paper's resolution (Section III): the SVO mass decreased in 0.001 kg steps
from 0.15 kg until the loop goes unstable (Table I, K_T = 2000 N/m), the coordination
stiffness increased in 100 N/m steps from 2000 N/m (Table II, m_O = 0.15 kg); the exact
eigenvalue boundary stands beside each. Table rows are the steady-state copy positions
of configs/three_users_*.yaml at the boundary found; Table III is Δ (eq. 16) of those.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from haptic_coop.orchestrator.analysis import stability
from haptic_coop.orchestrator.analysis.metrics import delta
from haptic_coop.orchestrator.analysis.reference import simulate
from haptic_coop.orchestrator.config import ConfigError, load, resolved
from haptic_coop.orchestrator.config.variant import variant

# The paper's two setups, as shipped configs (orchestrator.config.find_config finds them from any folder):
# the schemes it compares, S_1N and S_2N (peer.model.schemes), in the paper's order.
PAPER_CONFIGS = {"traditional": "three_users_trad.yaml", "averaged": "three_users_avg.yaml"}
PAPER_SCHEMES = tuple(PAPER_CONFIGS)
LABEL = {"traditional": "S_13", "averaged": "S_23"}
MASS_STEP_KG = 0.001
STIFFNESS_STEP_N_PER_M = 100.0
TABLE1_STIFFNESS = 2000.0  # K_T of Table I [N/m]
TABLE2_MASS = 0.15  # m_O of Table II [kg]
STEPS_PER_SCHEME = 4  # progress steps of reproduce() per scheme

# The paper's Figs 4-7: the scheme and the parameters of each (Section III), at the paper's own values.
PAPER_FIGURES = {
    4: ("traditional", {"svo.mass_kg": 0.142, "coordination.stiffness": TABLE1_STIFFNESS}),
    5: ("averaged", {"svo.mass_kg": 0.076, "coordination.stiffness": TABLE1_STIFFNESS}),
    6: ("traditional", {"svo.mass_kg": TABLE2_MASS, "coordination.stiffness": 31500.0}),
    7: ("averaged", {"svo.mass_kg": TABLE2_MASS, "coordination.stiffness": 33800.0}),
}

# The paper's numbers (../shared/paper_tables.json).
PAPER = {
    "table1": {
        "traditional": {"min_mass_kg": 0.142, "positions_final_m": [-0.0242, -0.0267, -0.0242]},
        "averaged": {"min_mass_kg": 0.076, "positions_final_m": [-0.0234, -0.0283, -0.0234]},
    },
    "table2": {
        "traditional": {"max_stiffness_n_per_m": 31500.0, "positions_final_m": [-0.025, -0.0251, -0.025]},
        "averaged": {"max_stiffness_n_per_m": 33800.0, "positions_final_m": [-0.0249, -0.0252, -0.0249]},
    },
    "table3": {
        "traditional": {"delta_fixed_stiffness_m": 1.2e-3, "delta_fixed_mass_m": 0.047e-3},
        "averaged": {"delta_fixed_stiffness_m": 2.3e-3, "delta_fixed_mass_m": 0.14e-3},
    },
}


def settled_positions(cfg: dict, tolerance_m: float = 1e-8) -> tuple[np.ndarray, float, float]:
    """Final copy positions (N,) [m] of a run long enough to be at steady state.

    Near the boundary the slowest mode (at Nyquist) decays like ρ^k with ρ close to 1, so
    the duration is chosen from ρ: enough steps for a 1 cm transient to fall below
    ``tolerance_m`` (at least 10 s, at most 600 s). Returns (positions, duration_s, last
    step-to-step change [m], which shows the run has settled).
    """
    rho = stability.spectral_radius(cfg)
    if rho >= 1.0:
        raise ConfigError(f"{cfg['name']}: unstable (ρ = {rho}), no steady state")
    steps = math.log(1e-2 / tolerance_m) / -math.log(rho)
    duration = min(600.0, max(10.0, math.ceil(steps / float(cfg["rate_hz"]))))
    trace = simulate({**cfg, "duration_s": duration})
    return trace.x_copy[-1], duration, float(np.max(np.abs(trace.x_copy[-1] - trace.x_copy[-2])))


def reproduce(overrides: list[str] | tuple[str, ...] = (), on_step: Callable[[str], None] | None = None) -> dict:
    """Every number of Tables I-III from this model, with the search details. Plain JSON-able dict.

    ``on_step(text)`` is called after each of the :data:`STEPS_PER_SCHEME` steps per scheme (progress)."""
    done = on_step or (lambda text: None)
    out: dict = {"table1": {}, "table2": {}, "table3": {}, "details": {}}
    for scheme, path in PAPER_CONFIGS.items():
        base = resolved(load(path, list(overrides)))
        # Both searches start from the paper's point (m_O = 0.15 kg, K_T = 2000 N/m).
        start = variant(base, {"coordination.stiffness": TABLE1_STIFFNESS, "svo.mass_kg": TABLE2_MASS})
        # Table I: lightest stable SVO at K_T = 2000 N/m.
        grid1 = stability.grid_search(start, "svo.mass_kg", MASS_STEP_KG)
        exact1 = stability.boundary(start, "svo.mass_kg")
        done(f"{LABEL[scheme]}: Table I search")
        cfg1 = variant(start, {"svo.mass_kg": grid1.value})
        x1, dur1, change1 = settled_positions(cfg1)
        done(f"{LABEL[scheme]}: Table I steady state")
        # Table II: stiffest stable coordination at m_O = 0.15 kg.
        grid2 = stability.grid_search(start, "coordination.stiffness", STIFFNESS_STEP_N_PER_M)
        exact2 = stability.boundary(start, "coordination.stiffness")
        done(f"{LABEL[scheme]}: Table II search")
        cfg2 = variant(start, {"coordination.stiffness": grid2.value})
        x2, dur2, change2 = settled_positions(cfg2)
        done(f"{LABEL[scheme]}: Table II steady state")
        n = len(base["users"])
        out["table1"][scheme] = {
            "min_mass_kg": grid1.value,
            "exact_min_mass_kg": exact1.value,
            "positions_final_m": x1.tolist(),
        }
        out["table2"][scheme] = {
            "max_stiffness_n_per_m": grid2.value,
            "exact_max_stiffness_n_per_m": exact2.value,
            "positions_final_m": x2.tolist(),
        }
        out["table3"][scheme] = {"delta_fixed_stiffness_m": float(delta(x1)), "delta_fixed_mass_m": float(delta(x2))}
        out["details"][scheme] = {
            "copy_mass_table1_kg": grid1.value / n,
            "copy_mass_table2_kg": TABLE2_MASS / n,
            "duration_s": [dur1, dur2],
            "last_change_m": [change1, change2],
            "spectral_radius": [stability.spectral_radius(cfg1), stability.spectral_radius(cfg2)],
            "delta_from_paper_table2_rounded_m": float(delta(np.array(PAPER["table2"][scheme]["positions_final_m"]))),
        }
    return out


def json_shape(result: dict) -> dict:
    """Exactly the documented --json shape: table1, table2, table3 (no details)."""
    return {k: result[k] for k in ("table1", "table2", "table3")}


def _diff(ours: float, paper: float) -> tuple[str, str]:
    d = ours - paper
    return f"{d:+.4g}", (f"{100 * d / paper:+.2f} %" if paper else "")


def rows(result: dict) -> dict[str, list[tuple[str, str, str, str, str]]]:
    """The human tables: {title: [(quantity, paper, ours, difference, relative)]}."""

    def boundary_rows(table: str, key: str, quantity: str) -> list:
        out = []
        for s in PAPER_CONFIGS:
            ours, paper = result[table][s], PAPER[table][s]
            out.append(
                (f"{LABEL[s]} {quantity} (grid)", f"{paper[key]:g}", f"{ours[key]:g}", *_diff(ours[key], paper[key]))
            )
            out.append((f"{LABEL[s]} {quantity} (exact)", "", f"{ours['exact_' + key]:.7g}", "", ""))
            for i, (a, b) in enumerate(zip(ours["positions_final_m"], paper["positions_final_m"], strict=False)):
                out.append((f"{LABEL[s]} x_O{i + 1} [m]", f"{b:g}", f"{a:.5f}", *_diff(a, b)))
        return out

    tables: dict[str, list] = {
        "Table I: minimum SVO mass, K_T = 2000 N/m": boundary_rows("table1", "min_mass_kg", "m_O min [kg]"),
        "Table II: maximum coordination stiffness, m_O = 0.15 kg": boundary_rows(
            "table2", "max_stiffness_n_per_m", "K_T max [N/m]"
        ),
    }
    r3 = []
    for s in PAPER_CONFIGS:
        ours, paper = result["table3"][s], PAPER["table3"][s]
        for key, what in (("delta_fixed_stiffness_m", "fixed K_T"), ("delta_fixed_mass_m", "fixed m_O")):
            r3.append(
                (f"{LABEL[s]} Δ [m], {what}", f"{paper[key]:.3g}", f"{ours[key]:.4g}", *_diff(ours[key], paper[key]))
            )
    tables["Table III: position coherence Δ (eq. 16)"] = r3
    return tables


def figure_configs(result: dict | None = None) -> list[tuple[str, str, dict]]:
    """(file stem, title, config) of the paper's Figs 4-7 at the paper's values, and, where this model's
    boundary (``result`` of :func:`reproduce`) differs from the paper's, at this model's value too."""
    out = []
    for fig, (scheme, values) in PAPER_FIGURES.items():
        base = resolved(load(PAPER_CONFIGS[scheme]))
        variants = [("paper", values)]
        if result is not None:
            table, key, name = (
                ("table1", "min_mass_kg", "svo.mass_kg")
                if fig in (4, 5)
                else ("table2", "max_stiffness_n_per_m", "coordination.stiffness")
            )
            ours = float(result[table][scheme][key])
            if ours != values[name]:
                variants.append(("model", {**values, name: ours}))
        for source, v in variants:
            title = (
                f"Fig. {fig} ({'the paper' if source == 'paper' else 'this model'}'s value): {LABEL[scheme]}, "
                f"m_O = {v['svo.mass_kg']:g} kg, K_T = {v['coordination.stiffness']:g} N/m"
            )
            out.append((f"fig{fig}_{source}", title, variant(base, v)))
    return out
