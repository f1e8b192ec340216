"""The figures are readable: legends name every colour and marker, arrows are large enough,
and no text runs over a line or another label."""

import itertools

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from ssprisk.paper import figures
from ssprisk.paper.reproduction import PAPER_RISKS
from ssprisk.rover.grid import paper_grid


@pytest.fixture(autouse=True)
def close_all():
    yield
    plt.close("all")


def legend_labels(fig):
    out = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    for ax in fig.axes:
        if ax.get_legend() is not None:
            out += [t.get_text() for t in ax.get_legend().get_texts()]
    return out


@pytest.mark.parametrize("shape", [(10, 10), (10, 20)])
def test_policy_maps_have_a_cell_type_legend_and_cells_a_third_of_an_inch(shape):
    fig = figures.fig_policies(*shape)
    assert set(figures.CELL_TYPES) <= set(legend_labels(fig))
    maps = [ax for ax in fig.axes if ax.images]
    assert len(maps) == len(PAPER_RISKS)
    fig.canvas.draw()
    for ax in maps:
        width_in = ax.get_window_extent().width / fig.dpi
        assert width_in / shape[1] >= 0.25, width_in / shape[1]  # inches per cell: arrows legible


def test_plot_policy_draws_its_own_legend_and_one_arrow_per_non_goal_cell():
    grid = paper_grid(4, 5)
    ax = figures.plot_policy(grid, np.zeros(grid.n_states, dtype=int))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == list(figures.CELL_TYPES)
    (quiver,) = [c for c in ax.collections if isinstance(c, matplotlib.quiver.Quiver)]
    assert quiver.N == grid.n_states - 1


def test_failure_vs_value_names_every_measure_and_shows_the_papers_points():
    rows = [
        {
            "grid": g,
            "risk": r.name,
            "J": 10.0 * (k + 1),
            "fr_exact": 0.1 * k,
            "J_paper": 5.0 + k,
            "fr_paper": 0.5 - 0.05 * k,
        }
        for g in ("10x10", "10x20")
        for k, r in enumerate(PAPER_RISKS)
    ]
    fig = figures.fig_failure_vs_value(pd.DataFrame(rows))
    labels = legend_labels(fig)
    assert all(r.name in labels for r in PAPER_RISKS) and "hollow: paper" in labels
    for ax in fig.axes[:2]:
        offsets = np.concatenate([c.get_offsets() for c in ax.collections])
        assert len(offsets) == 2 * len(PAPER_RISKS)  # ours and the paper's, for every measure
        assert {(5.0 + k, 0.5 - 0.05 * k) for k in range(5)} <= {tuple(np.round(p, 12)) for p in offsets}
        assert not ax.texts  # identified by marker, so no label can overlap another


def test_bounds_figure_text_crosses_no_line_and_the_bound_is_drawn_apart_from_j():
    fig = figures.fig_bounds()
    ax = fig.axes[0]
    fig.canvas.draw()
    (text,) = ax.texts
    box = text.get_window_extent()
    for line in ax.get_lines():
        xy = ax.transData.transform(line.get_xydata())
        inside = (xy[:, 0] >= box.x0) & (xy[:, 0] <= box.x1) & (xy[:, 1] >= box.y0) & (xy[:, 1] <= box.y1)
        if line.get_linestyle() not in ("None", ""):
            assert not inside.any(), line.get_label()
        # a vertical line crosses the box between its two points: check the x position too
        if np.ptp(xy[:, 0]) == 0:
            assert not box.x0 <= xy[0, 0] <= box.x1
    styles = {line.get_label(): (line.get_linestyle(), line.get_marker()) for line in ax.get_lines()}
    assert styles["CVaR: exact J*"][0] == "-" and styles["CVaR: robust bound (= J* here)"] == ("None", "o")


def test_static_vs_nested_draws_both_objectives_from_es_point_and_the_floor():
    base = {"variant": "uniform 0.1 (Table 1)", "floor": 0.3}
    rows = []
    for g in ("4x5", "10x10"):
        rows.append({**base, "grid": g, "objective": "E", "risk": "E", "fr": 0.4})
        for obj, risk in itertools.product(("nested", "static"), ("CVaR_0.7", "CVaR_0.3", "EVaR_0.7", "EVaR_0.3")):
            rows.append({**base, "grid": g, "objective": obj, "risk": risk, "fr": 0.6 if obj == "nested" else 0.5})
    fig = figures.fig_static_vs_nested(pd.DataFrame(rows))
    assert {"nested", "static", "collision floor"} <= set(legend_labels(fig))
    for ax in fig.axes:
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        for obj, fr in (("nested", 0.6), ("static", 0.5)):
            assert list(lines[obj].get_ydata()) == [0.4, fr, fr, fr, fr]  # from E's point, one per measure
        assert list(lines["collision floor"].get_ydata()) == [0.3, 0.3]


def test_static_policies_draw_four_maps_with_their_values_and_one_cell_legend():
    fig = figures.fig_static_policies(4, 5)
    titles = [ax.get_title() for ax in fig.axes]
    assert len(titles) == 4 and titles[0].startswith("E:") and "(full budget)" in titles[2]
    assert titles[3].startswith("static EVaR_0.3")
    assert {"obstacle", "start", "goal"} <= set(legend_labels(fig))
    for ax in fig.axes:  # one arrow per non-goal cell of the 4x5 map
        assert sum(len(c.get_offsets()) for c in ax.collections if hasattr(c, "U")) == 19
