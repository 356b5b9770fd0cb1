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
