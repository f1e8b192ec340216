"""The figures are readable: every figure follows ssprisk.paper.style (fonts >= MIN_FONT, the
palette, series told apart without colour, labelled axes, no empty panel), the policy maps frame
exactly the cells that differ from E and draw the most likely path, uncertified values are hollow
and not joined, and no text runs over a line or another label."""

import itertools
import re

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.text import Text

import ssprisk
from ssprisk.paper import figures, maps, style
from ssprisk.paper.reproduction import PAPER_RISKS, iteration_counts
from ssprisk.rover.grid import paper_grid

RISK_NAMES = [r.name for r in PAPER_RISKS]
GRIDS = ("4x5", "10x10", "10x20")


pytestmark = pytest.mark.usefixtures("close_figures")  # tests/conftest.py


# ----------------------------------------------------------------------------- synthetic inputs
def failure_table():
    return pd.DataFrame(
        {"grid": g, "risk": r, "J": 10.0 * (k + 1), "fr_exact": 0.1 * k, "J_paper": 5.0 + k, "fr_paper": 0.5 - 0.05 * k}
        for g in ("10x10", "10x20")
        for k, r in enumerate(RISK_NAMES)
    )


def sensitivity_frame(bad=(("10x20", "EVaR_0.3", 0.2),)):
    rows = []
    for g, (k, r), slip in itertools.product(GRIDS, enumerate(RISK_NAMES), (0.0, 0.1, 0.2)):
        status = "optimal_inaccurate" if (g, r, slip) in bad else "optimal"
        rows.append({"grid": g, "risk": r, "slip": slip, "J": (k + 2.0) ** (1 + 10 * slip), "status": status,
                     "fr_exact": min(1.0, 0.1 * k + slip), "J_paper": 10.0 + k, "fr_paper": 0.3})  # fmt: skip
    return pd.DataFrame(rows)


VARIANTS = [f"model {i}" for i in range(9)]


def panel_frame():
    rows = []
    for (i, v), (j, g), (k, r) in itertools.product(enumerate(VARIANTS), enumerate(GRIDS), enumerate(RISK_NAMES)):
        status = "max_iter" if (i, r) == (2, "EVaR_0.3") else "optimal"
        rows.append({"variant": v, "grid": g, "risk": r, "fr": 0.39 + 0.01 * k, "floor": 0.38 + 0.005 * j + 0.001 * i,
                     "status": status, "J": 1.0 + k})  # fmt: skip
    return pd.DataFrame(rows)


def static_frame():
    base = {"variant": "uniform 0.1 (Table 1)", "floor": 0.3}
    rows = []
    for g in ("4x5", "10x10"):
        rows.append({**base, "grid": g, "objective": "E", "risk": "E", "fr": 0.4})
        for obj, risk in itertools.product(("nested", "static"), ("CVaR_0.7", "CVaR_0.3", "EVaR_0.7", "EVaR_0.3")):
            rows.append({**base, "grid": g, "objective": obj, "risk": risk, "fr": 0.6 if obj == "nested" else 0.5})
    return pd.DataFrame(rows)


def safety_frames():
    front = pd.DataFrame(
        {"model": m, "p_failure": p, "expected_cost": c, "multiplier": 0.0}
        for m in ("4x5 C=5", "4x5 C=100", "FrozenLake 8x8 hole=0")
        for p, c in ((0.1, 9.0), (0.4, 7.0), (0.9, 6.0))
    )
    points = pd.DataFrame(
        {"model": m, "objective": o, "risk": r, "p_failure": 0.9, "expected_cost": 6.5}
        for m in ("4x5 C=5", "4x5 C=100", "FrozenLake 8x8 hole=0")
        for o, r in (("nested", "E"), ("nested", "CVaR_0.3"), ("static", "CVaR_0.3"))
    )
    return front, points


def headroom_frame():
    rng = np.random.default_rng(0)
    return pd.DataFrame(
        {"variant": v, "grid": g, "map_seed": s, "headroom": rng.uniform(0, 0.3)}
        for v in VARIANTS[:3]
        for g in GRIDS
        for s in range(5)
    )


def small_render():
    g = paper_grid(4, 5)
    sol = ssprisk.solve(g.ssp, "cvar:0.3")
    e = ssprisk.solve(g.ssp, "e")
    _, ax = figures.render_policy(g.ssp, sol.policy, (4, 5), arrows="→←↑↓", origin="lower",
                                  marks={"obstacle": g.obstacles}, reference=e.policy, path=True)  # fmt: skip
    return ax.figure


def small_plot_policy():
    g = paper_grid(4, 5)
    e = ssprisk.solve(g.ssp, "e")
    return figures.plot_policy(g, ssprisk.solve(g.ssp, "evar:0.3").policy, reference=e.policy).figure


FIGURES = {
    "worst_case": figures.fig_worst_case,
    "convergence": lambda: figures.fig_convergence(M=4, N=5),
    "bounds": figures.fig_bounds,
    "failure_vs_value": lambda: figures.fig_failure_vs_value(failure_table()),
    "sensitivity": lambda: figures.fig_sensitivity(sensitivity_frame()),
    "model_panel": lambda: figures.fig_model_panel(panel_frame()),
    "static_vs_nested": lambda: figures.fig_static_vs_nested(static_frame()),
    "safety_frontier": lambda: figures.fig_safety_frontier(*safety_frames()),
    "headroom": lambda: figures.fig_headroom(headroom_frame()),
    "policies": lambda: figures.fig_policies(4, 5),
    "static_policies": lambda: figures.fig_static_policies(4, 5),
    "plot_policy": small_plot_policy,
    "render_policy": small_render,
}


@pytest.fixture(scope="module")
def drawn():
    """Every figure function's figure, drawn once (tick labels exist only after a draw)."""
    out = {}
    for name, make in FIGURES.items():
        fig = make()
        fig.canvas.draw()
        out[name] = fig
    yield out
    plt.close("all")


# ----------------------------------------------------------------------------- the style, for every figure
def legends(fig):
    return [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]


def legend_labels(fig):
    return [t.get_text() for leg in legends(fig) for t in leg.get_texts()]


def visible_axes(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


ALLOWED = {to_rgba(c)[:3] for c in (*style.COLORS, *style.CELL_COLORS)}


def in_palette(color) -> bool:
    r, g, b, a = to_rgba(color)
    return a == 0 or (r, g, b) in ALLOWED or max(r, g, b) - min(r, g, b) < 1e-9  # a palette colour or a grey


def colors_of(artist):
    if isinstance(artist, Line2D):
        return [artist.get_color(), artist.get_markerfacecolor(), artist.get_markeredgecolor()]
    if isinstance(artist, Patch):
        return [artist.get_facecolor(), artist.get_edgecolor()]
    if isinstance(artist, matplotlib.collections.Collection):
        return [*artist.get_facecolors(), *artist.get_edgecolors()]
    if isinstance(artist, Text):
        return [artist.get_color()]
    if isinstance(artist, matplotlib.image.AxesImage):
        return list(artist.get_cmap().colors)
    return []


def signature(handle):
    """What tells a legend entry apart in greyscale: its marker, line style and fill, or its hatch and lightness."""
    if isinstance(handle, Line2D):
        ls = handle.get_linestyle() if handle.get_linewidth() > 0 else "None"
        hollow = str(handle.get_markerfacecolor()).lower() == "none"
        return ("line", handle.get_marker(), ls, hollow)
    r, g, b, a = to_rgba(handle.get_facecolor())
    lightness = round(0.2126 * r + 0.7152 * g + 0.0722 * b, 1) if a else None
    return ("patch", handle.get_hatch() or "", lightness)


@pytest.mark.parametrize("name", FIGURES)
def test_every_text_is_at_least_min_font(drawn, name):
    small = [(t.get_text(), t.get_fontsize()) for t in drawn[name].findobj(Text)
             if t.get_text() and t.get_visible() and t.get_fontsize() < style.MIN_FONT]  # fmt: skip
    assert not small


@pytest.mark.parametrize("name", FIGURES)
def test_every_colour_is_in_the_palette(drawn, name):
    off = [c for a in drawn[name].findobj() if a.get_visible() for c in colors_of(a) if not in_palette(c)]
    assert not off, off[:5]


@pytest.mark.parametrize("name", FIGURES)
def test_no_empty_axes(drawn, name):
    for ax in visible_axes(drawn[name]):
        content = ax.lines or ax.collections or ax.images or ax.patches or ax.texts or ax.get_legend()
        assert content, ax.get_title()


@pytest.mark.parametrize("name", FIGURES)
def test_every_axis_is_labelled(drawn, name):
    for ax in visible_axes(drawn[name]):
        if ax.images or not ax.axison:  # a map, or a panel that holds the legend
            continue
        for axis in ("x", "y"):  # a label here, or on an axes that shares this axis (the outer ones)
            siblings = getattr(ax, f"get_shared_{axis}_axes")().get_siblings(ax)
            assert any(getattr(s, f"get_{axis}label")() for s in [ax, *siblings]), (axis, ax.get_title())


@pytest.mark.parametrize("name", FIGURES)
def test_eps_is_the_tail_mass_and_never_a_confidence_level(drawn, name):
    for t in drawn[name].findobj(Text):
        assert not re.search(r"\beps\b|confidence level", t.get_text()), t.get_text()


def explains_a_fill(label: str) -> bool:
    # "filled: ..." and "hollow: ..." entries explain what a fill means, they are no series
    return label.startswith(("filled:", "hollow:"))


@pytest.mark.parametrize("name", FIGURES)
def test_series_are_told_apart_without_colour(drawn, name):
    fig = drawn[name]
    for leg in legends(fig):
        seen = {}
        for handle, text in zip(leg.legend_handles, leg.get_texts(), strict=True):
            if not explains_a_fill(text.get_text()):
                seen.setdefault(signature(handle), set()).add(text.get_text())
        assert all(len(labels) == 1 for labels in seen.values()), seen
    for ax in visible_axes(fig):
        seen = {}
        for line in ax.get_lines():
            if not line.get_label().startswith("_"):
                seen.setdefault(signature(line), set()).add(line.get_label())
        assert all(len(labels) == 1 for labels in seen.values()), seen


# ----------------------------------------------------------------------------- the policy maps
def cell_of(xy, N):
    c, r = (int(np.rint(v)) for v in xy)
    return r * N + c


def framed_states(ax, N):
    return sorted(cell_of((p.get_x() + p.get_width() / 2, p.get_y() + p.get_height() / 2), N)
                  for p in ax.patches if p.get_gid() == "differs")  # fmt: skip


def path_states(ax, N):
    (line,) = [ln for ln in ax.get_lines() if ln.get_gid() == "path"]
    return [cell_of(xy, N) for xy in line.get_xydata()]


def most_likely_successor(P, s, a):
    return int(np.argmax(P[a, s]))  # the first maximum: the smaller state on a tie


def assert_follows(ssp, policy, states):
    P, _ = ssp.to_dense()
    assert states[0] == ssp.start
    for s, t in itertools.pairwise(states):
        assert t == most_likely_successor(P, s, policy[s])
    last = states[-1]
    assert ssp.is_goal[last] or most_likely_successor(P, last, policy[last]) in states  # goal, or a repeat next


@pytest.mark.parametrize("shape", [(4, 5), (10, 20)])
def test_policy_maps_frame_the_cells_that_differ_from_e_and_draw_the_most_likely_path(shape):
    M, N = shape
    fig = figures.fig_policies(M, N)
    assert set(figures.CELL_TYPES) | {"action differs from E", "most likely path"} <= set(legend_labels(fig))
    grid = paper_grid(M, N)
    e = ssprisk.solve(grid.ssp, "e").policy
    panels = [ax for ax in fig.axes if ax.images]
    assert len(panels) == len(PAPER_RISKS) and len(fig.axes) == len(PAPER_RISKS) + (N >= 1.5 * M)
    fig.canvas.draw()
    for ax, risk in zip(panels, PAPER_RISKS, strict=True):
        pol = ssprisk.solve(grid.ssp, risk, on_failure="return").policy
        expected = [] if risk.name == "E" else np.flatnonzero((pol != e) & ~grid.ssp.is_goal).tolist()
        assert framed_states(ax, N) == expected
        assert f"{len(expected)} cell" in ax.get_title() or risk.name == "E"
        assert_follows(grid.ssp, pol, path_states(ax, N))
        width_in = ax.get_window_extent().width / fig.dpi
        assert width_in / N >= 0.25, width_in / N  # inches per cell: arrows legible


def test_plot_policy_draws_its_own_legend_and_one_arrow_per_non_goal_cell():
    grid = paper_grid(4, 5)
    ax = figures.plot_policy(grid, np.zeros(grid.n_states, dtype=int))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [*figures.CELL_TYPES, "most likely path"]
    (quiver,) = [c for c in ax.collections if isinstance(c, matplotlib.quiver.Quiver)]
    assert quiver.N == grid.n_states - 1
    assert_follows(grid.ssp, np.zeros(grid.n_states, dtype=int), path_states(ax, grid.N))
    hatched = sorted(cell_of((p.get_x() + 0.5, p.get_y() + 0.5), grid.N) for p in ax.patches
                     if p.get_gid() == "hatch" and p.get_hatch() == maps.HATCH)  # fmt: skip
    assert hatched == sorted(set(grid.obstacles) - set(grid.uncertain))  # obstacles hatched, uncertain ones not


def test_render_policy_frames_and_path_on_request_only():
    g = paper_grid(4, 5)
    pol, e = ssprisk.solve(g.ssp, "evar:0.3").policy, ssprisk.solve(g.ssp, "e").policy
    _, plain = figures.render_policy(g.ssp, pol, (4, 5), origin="lower")
    assert not [p for p in plain.patches if p.get_gid() == "differs"] and not plain.get_lines()
    _, ax = figures.render_policy(g.ssp, pol, (4, 5), origin="lower", reference=e, path=True)
    assert framed_states(ax, 5) == np.flatnonzero((pol != e) & ~g.ssp.is_goal).tolist()
    assert_follows(g.ssp, pol, path_states(ax, 5))


def test_most_likely_path_stops_at_a_repeat_and_follows_a_budget_dependent_policy():
    g = paper_grid(4, 5)
    stay = np.full(g.n_states, 1)  # west: the start is in column 0, so it stays put
    assert figures.most_likely_path(g.ssp, stay).tolist() == [g.ssp.start]
    sol = ssprisk.solve_static(g.ssp, "cvar:0.3")
    states = figures.most_likely_path(g.ssp, sol.policy)
    P, _ = g.ssp.to_dense()
    paid = 0
    for s, t in itertools.pairwise(states):
        a = sol.policy.actions_at(paid)[s]
        assert t == most_likely_successor(P, s, a)
        paid += int(sol.policy.units(g.ssp.cost[s, a]))
    assert g.ssp.is_goal[states[-1]]


def test_static_policies_show_static_cvar_at_full_budget_and_after_part_of_it_is_paid():
    fig = figures.fig_static_policies(4, 5)
    titles = [ax.get_title() for ax in fig.axes if ax.images]
    assert len(titles) == 5 and titles[0].startswith("E")
    assert "full budget" in titles[2] and "of b* paid" in titles[3] and titles[4].startswith("static EVaR_0.3")
    assert {"obstacle", "start", "goal", "action differs from E"} <= set(legend_labels(fig))
    for ax in fig.axes[:5]:  # one arrow per non-goal cell of the 4x5 map
        assert sum(len(c.get_offsets()) for c in ax.collections if hasattr(c, "U")) == 19
    assert not fig.axes[5].axison and fig.axes[5].get_legend() is not None  # the sixth panel: the legend


# ----------------------------------------------------------------------------- the other figures
def test_convergence_is_on_the_rover_grid_and_agrees_with_notebook_03s_table():
    risks = [ssprisk.Expectation(), ssprisk.CVaR(0.3)]
    fig = figures.fig_convergence(M=4, N=5, risks=risks)
    table = iteration_counts(paper_grid(4, 5).ssp, risks)
    for ax, risk in zip(fig.axes, risks, strict=True):
        assert ax.get_xscale() == "symlog" and ax.get_yscale() == "log"
        labels = {ln.get_label().split(":")[0]: ln for ln in ax.get_lines()}
        for name, col in (("VI, J0 = 0", "vi"), ("PI", "pi"), ("Newton", "newton")):
            n = int(table.loc[risk.name, col])
            assert f"{name}: {n} iterations" in [ln.get_label() for ln in ax.get_lines()]
            assert len(labels[name].get_xdata()) >= 1


def test_failure_vs_value_names_every_measure_and_shows_the_papers_points():
    fig = figures.fig_failure_vs_value(failure_table())
    labels = legend_labels(fig)
    assert all(r in labels for r in RISK_NAMES) and "hollow: paper" in labels
    for ax in fig.axes[:2]:
        offsets = np.concatenate([c.get_offsets() for c in ax.collections])
        assert len(offsets) == 2 * len(PAPER_RISKS)  # ours and the paper's, for every measure
        assert {(5.0 + k, 0.5 - 0.05 * k) for k in range(5)} <= {tuple(np.round(p, 12)) for p in offsets}
        assert not ax.texts  # identified by marker, so no label can overlap another


def test_sensitivity_draws_uncertified_values_hollow_and_apart_from_the_line():
    sens = sensitivity_frame()
    fig = figures.fig_sensitivity(sens)
    assert style.uncertified_handle().get_label() in legend_labels(fig)
    top_right = fig.axes[2]  # J* on 10x20 (row 0, column 2)
    (joined,) = [ln for ln in top_right.get_lines() if ln.get_label() == "EVaR_0.3"]
    assert list(joined.get_xdata()) == [0.0, 0.1]  # the uncertified slip 0.2 is not on the line
    hollow = [ln for ln in top_right.get_lines() if str(ln.get_markerfacecolor()).lower() == "none"]
    assert [list(ln.get_xdata()) for ln in hollow] == [[0.2]]
    bad = sens[(sens.grid == "10x20") & (sens.risk == "EVaR_0.3") & (sens.slip == 0.2)].J.iloc[0]
    assert hollow[0].get_ydata()[0] == bad
    for ax in fig.axes:  # every other value is certified: solid markers, no vertical drop
        lines = [ln for ln in ax.get_lines() if ln.get_label() in RISK_NAMES]
        assert all(np.all(np.diff(ln.get_xdata()) > 0) for ln in lines)
    clean = figures.fig_sensitivity(sensitivity_frame(bad=()))
    assert style.uncertified_handle().get_label() not in legend_labels(clean)


def test_model_panel_is_small_multiples_of_markers_with_distinct_floors():
    panel = panel_frame()
    fig = figures.fig_model_panel(panel)
    axes = visible_axes(fig)
    assert [ax.get_title() for ax in axes] == VARIANTS
    assert all(ax.get_ylim() == axes[0].get_ylim() for ax in axes)  # a shared y-axis
    for i, ax in enumerate(axes):
        points = [ln for ln in ax.get_lines() if ln.get_marker() not in ("None", "", None)]
        assert all(ln.get_linestyle() == "None" for ln in points)  # no line joins the measures
        floors = [ln for ln in ax.get_lines() if ln.get_marker() in ("None", "", None)]
        assert len({ln.get_linestyle() for ln in floors}) == len(GRIDS)  # each grid's floor its own style
        hollow = [ln for ln in points if str(ln.get_markerfacecolor()).lower() == "none"]
        assert len(hollow) == (len(GRIDS) if i == 2 else 0)  # model 2's EVaR_0.3 is not certified
    assert style.uncertified_handle().get_label() in legend_labels(fig)
    assert min(t.get_fontsize() for leg in legends(fig) for t in leg.get_texts()) >= style.MIN_FONT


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
    assert ax.get_xlabel() == "tail mass ε"


def test_static_vs_nested_draws_both_objectives_from_es_point_and_the_floor():
    fig = figures.fig_static_vs_nested(static_frame())
    assert {"nested", "static", "collision floor"} <= set(legend_labels(fig))
    for ax in fig.axes:
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        for obj, fr in (("nested", 0.6), ("static", 0.5)):
            assert list(lines[obj].get_ydata()) == [0.4, fr, fr, fr, fr]  # from E's point, one per measure
            assert lines[obj].get_linestyle() == "None"  # the measures are categories
        assert list(lines["collision floor"].get_ydata()) == [0.3, 0.3]


def test_the_style_context_keeps_the_interactive_mode_its_body_sets():
    # the inline backend of a notebook turns interactive mode on when its first figure loads it: the
    # context must not revert that, or no later figure of the notebook is shown
    import matplotlib as mpl

    from ssprisk.paper.style import figure_style

    was = mpl.is_interactive()
    try:
        mpl.interactive(False)
        with figure_style():
            mpl.interactive(True)
        assert mpl.is_interactive()
        with figure_style():
            assert mpl.rcParams["legend.fontsize"] >= 8
        assert mpl.is_interactive()
    finally:
        mpl.interactive(was)
