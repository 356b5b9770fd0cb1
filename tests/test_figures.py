"""Figures that cannot mislead: titles inside their figure, the reference beneath the copies, clipped
axes that say so, hand targets drawn, Δ defined on its axis, and the final Δ the tables' own."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from haptic_coop.orchestrator.analysis.metrics import delta  # noqa: E402
from haptic_coop.orchestrator.analysis.paper import settled_positions  # noqa: E402
from haptic_coop.orchestrator.analysis.reference import simulate  # noqa: E402
from haptic_coop.orchestrator.config import load, resolved  # noqa: E402
from haptic_coop.orchestrator.report import plots  # noqa: E402
from haptic_coop.orchestrator.report.run_files import hand_targets  # noqa: E402

LONG = "three_users_avg: lockstep, 3 peer processes, averaged, N = 3, m_O = 0.15 kg, K_T = 2000 N/m, T_d = 1 ms"


@pytest.fixture
def drawn(monkeypatch):
    """The figures plots would save, kept open (``drawn`` lists them) instead."""
    figures: list = []

    def keep(fig, path):
        fig.canvas.draw()
        figures.append(fig)
        return path

    monkeypatch.setattr(plots, "_save", keep)
    yield figures
    for f in figures:
        plt.close(f)


def test_a_long_title_is_wrapped_between_items_inside_its_figure():
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=110)
    plots.fit_title(ax, LONG + "\npartial: interrupted at step 440 of 2000")
    fig.canvas.draw()
    box = ax.title.get_window_extent()
    assert box.x0 >= 0 and box.x1 <= fig.bbox.x1, (box, fig.bbox)
    lines = ax.get_title().split("\n")
    assert len(lines) == 3 and "T_d = 1 ms" in lines[1] and lines[0].endswith(",")
    plt.close(fig)


def test_the_run_figure_draws_reference_beneath_targets_and_says_what_is_clipped(drawn):
    cfg = resolved(load("configs/scenario_forces.yaml", []))
    trace = simulate(cfg)
    targets = hand_targets(cfg, len(trace.t_s))
    assert list(targets) == [2]  # user 2 is the hand
    plots.plot_positions(trace, "unused.png", "t", reference=trace, targets=targets)
    fig = drawn[0]
    top, *_, relative = fig.axes
    lines = top.get_lines()
    copies = [ln for ln in lines if ln.get_linestyle() == "--"]
    reference = [ln for ln in lines if ln.get_linestyle() == ":"]
    assert reference and all(r.get_zorder() < c.get_zorder() for r in reference for c in copies)
    dashdot = [ln for ln in lines if ln.get_linestyle() == "-."]
    assert len(dashdot) == 1 and np.array_equal(dashdot[0].get_ydata(), targets[2])
    # the relative panel's scale follows the settled part: the transient it leaves out is named
    notes = [t.get_text() for t in relative.texts]
    assert any(n.startswith("off scale until") and n.endswith("mm") for n in notes), notes


def test_delta_is_defined_on_its_axis_and_its_final_value_is_the_tables(drawn):
    cfg = resolved(load("configs/three_users_avg.yaml", ["coordination.stiffness=34000"]))
    trace = simulate(cfg)
    x, after, _ = settled_positions(cfg)
    final = (float(delta(x)), f"steady-state Δ (after {after:g} s, as Table III)")
    plots.plot_delta(trace, "unused.png", LONG, final=final)
    ax = drawn[0].axes[0]
    assert ax.get_title().endswith(plots.DELTA_DEFINITION) and "eq. (16)" in ax.get_ylabel()
    (legend,) = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == f"{final[1]} = {final[0]:.3g} m"
    assert abs(final[0] - float(delta(trace.x_copy[-1]))) > 1e-4  # the last drawn step is not the steady state


@pytest.fixture
def saved(monkeypatch):
    """Every figure saved (and closed) by the code under test, kept open and drawn here instead."""
    import matplotlib.figure

    figures: list = []
    close = plt.close
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, *a, **k: figures.append(self))
    monkeypatch.setattr(plt, "close", lambda fig=None: None)
    yield figures
    for f in figures:
        close(f)


def _grid_rows(xs, ys, value):
    return [
        {"network.delay_ms": x, "svo.mass_kg": y, "spectral_radius": value(x, y), "stable": value(x, y) < 1}
        for x in xs
        for y in ys
    ]


def test_the_rho_heat_map_is_centred_on_1_on_the_values_true_spacing(saved, tmp_path):
    from matplotlib.colors import TwoSlopeNorm

    from haptic_coop.orchestrator.report.analysis_plots import plot_grid

    xs, ys = [1, 2, 5, 10, 20], [0.05, 0.1, 0.15]
    rows = _grid_rows(xs, ys, lambda x, y: 0.98 + 0.004 * x - 0.1 * (y - 0.05))  # ρ from 0.96 to 1.06
    plot_grid(rows, ["network.delay_ms", "svo.mass_kg"], "spectral_radius", tmp_path / "g.png", "t")
    ax = saved[0].axes[0]
    (mesh,) = ax.collections
    assert isinstance(mesh.norm, TwoSlopeNorm) and mesh.norm.vcenter == 1.0
    assert mesh.norm(1.02) > 0.5 > mesh.norm(0.99)  # 1.02 is on the unstable side of the colours, 0.99 not
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"  # 1, 2, 5, 10, 20: even on a log axis
    edges = np.unique(mesh.get_coordinates()[0, :, 0])
    assert np.allclose(edges[1:-1], np.sqrt(np.array(xs[1:]) * np.array(xs[:-1])))  # geometric cell edges
    assert ax.get_xlabel() == "one-way delay T_d [ms]" and ax.get_ylabel() == "SVO mass m_O [kg]"


def test_a_diverged_point_does_not_set_the_colour_scale(saved, tmp_path):
    from haptic_coop.orchestrator.report.analysis_plots import plot_grid

    rows = [
        {"network.delay_ms": x, "coordination.stiffness": k, "delta_final_m": 1e90 if k > 3000 else 1e-4 * x}
        | {"stable": k <= 3000}
        for x in (1, 2, 3)
        for k in (1000, 2000, 4000)
    ]
    plot_grid(rows, ["network.delay_ms", "coordination.stiffness"], "delta_final_m", tmp_path / "g.png", "t")
    (mesh,) = saved[0].axes[0].collections
    assert mesh.norm.vmax == pytest.approx(3e-4)  # the stable points' largest Δ, not the diverged 10⁹⁰ m
    assert "no colour" in saved[0].axes[0].get_legend().get_texts()[0].get_text()


def test_names_go_in_the_legend_beside_the_data_numbers_along_x(saved, tmp_path):
    from haptic_coop.orchestrator.report.analysis_plots import plot_grid

    rows = [
        {"scheme": s, "coordination.stiffness": k, "spectral_radius": 0.9 + k / 1e5}
        for s in ("traditional", "averaged")
        for k in (2000, 10000, 4000)
    ]
    plot_grid(rows, ["scheme", "coordination.stiffness"], "spectral_radius", tmp_path / "g.png", "t")
    ax = saved[0].axes[0]
    assert ax.get_xlabel() == "coordination stiffness K_T [N/m]"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[:2] == ["traditional (S_1N)", "averaged (S_2N)"]
    assert ax.get_legend().get_bbox_to_anchor().x0 >= ax.bbox.x1 - 1  # outside the axes, on the right
    assert list(ax.get_lines()[0].get_xdata()) == [2000, 4000, 10000]
