"""The diagrams of the candidate models (model_diagrams.py) and of static EVaR's bracket over beta
(evar_bracket.py): their numbers are the models' and the solves' own, checked independently."""

import dataclasses
import itertools

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

import ssprisk
from ssprisk.paper import style
from ssprisk.paper.evar_bracket import bracket_trace, fig_evar_bracket, solves_needed
from ssprisk.paper.model_diagrams import DIAGRAM_OBSTACLE, cell_transitions, fig_model_diagrams
from ssprisk.paper.variants import MODEL_VARIANTS
from ssprisk.rover.grid import ACTIONS, paper_grid
from ssprisk.rover.gridworld import hazard_cells, slip_kernel, step_targets
from ssprisk.static.entropic import ERMResult
from ssprisk.static.evar import evar_search
from ssprisk.status import ILL_POSED, OPTIMAL

pytestmark = pytest.mark.usefixtures("close_figures")  # tests/conftest.py


def _kernel_row(opts):
    """The slip kernel's row of the diagram's cell (the centre of a 3 x 3 grid, obstacle North), aiming East."""
    obstacles = np.zeros(9, bool)
    obstacles[DIAGRAM_OBSTACLE[0] * 3 + DIAGRAM_OBSTACLE[1]] = True
    W = slip_kernel(step_targets(3, 3), obstacles, opts["slip"], opts.get("slip_model", "uniform"))
    return W[4, ACTIONS.index("E")]


@pytest.mark.parametrize("name", list(MODEL_VARIANTS))
def test_the_diagram_probabilities_are_the_slip_kernels(name):
    opts = MODEL_VARIANTS[name]
    t = cell_transitions(opts)
    assert list(t.probabilities) == list(ACTIONS)
    assert sum(t.probabilities.values()) == pytest.approx(1.0, abs=1e-15)
    assert [t.probabilities[d] for d in ACTIONS] == pytest.approx(_kernel_row(opts), abs=1e-15)
    assert t.slip_here == pytest.approx(opts["slip"], abs=1e-15)  # the diagram's cell is a hazard cell


def test_celltype_slips_on_obstacles_and_their_neighbours_only():
    opts = MODEL_VARIANTS["celltype 0.1"]
    assert cell_transitions(opts).slip_away == 0.0
    assert cell_transitions(MODEL_VARIANTS["uniform 0.1 (Table 1)"]).slip_away == pytest.approx(0.1, abs=1e-15)
    obstacles = np.zeros(9, bool)
    obstacles[7] = True
    hazard = hazard_cells(step_targets(3, 3), obstacles)
    assert np.flatnonzero(hazard).tolist() == [4, 6, 7, 8]  # the obstacle and its 4-neighbours


def test_toward_obstacles_sends_the_whole_slip_into_the_obstacle():
    p = cell_transitions(MODEL_VARIANTS["toward_obstacles 0.1"]).probabilities
    assert p["N"] == pytest.approx(0.1, abs=1e-15) and p["W"] == p["S"] == 0.0


@pytest.mark.parametrize(
    ("opts", "after", "cost"),
    [
        ({"slip": 0.1}, "moves on", 5.0),
        ({"slip": 0.1, "obstacle_mode": "crash", "collision_cost": 100.0}, "goal", 100.0),
        ({"slip": 0.1, "obstacle_mode": "reset", "collision_cost": 20.0}, "start", 20.0),
        ({"slip": 0.1, "obstacle_mode": "wall", "collision_cost": 5.0}, "stays", 5.0),
        ({"slip": 0.1, "obstacle_mode": "fail", "collision_cost": 7.0}, "ends", 7.0),
    ],
)
def test_what_an_obstacle_does(opts, after, cost):
    t = cell_transitions(opts)
    assert (t.after, t.obstacle_cost) == (after, cost)
    assert f"{cost:g}" in t.effect()


def test_the_model_diagram_has_a_panel_per_model_and_readable_text():
    fig = fig_model_diagrams()
    assert [ax.get_title() for ax in fig.axes] == list(MODEL_VARIANTS)
    fig.canvas.draw()
    sizes = [t.get_fontsize() for ax in fig.axes for t in ax.texts]
    assert min(sizes) >= style.MIN_FONT


@pytest.fixture(scope="module")
def evar_4x5():
    grid = paper_grid(4, 5)
    sol = ssprisk.solve_static(grid.ssp, "evar:0.3")
    return grid, sol, bracket_trace(grid.ssp, sol)


def test_the_replayed_search_solves_the_recorded_points_and_ends_on_the_recorded_bracket(evar_4x5):
    _, sol, trace = evar_4x5
    assert sorted(trace.beta) == [b for b, _, _ in sol.stats.beta_points]
    last = trace.iloc[-1]
    assert (last.lower, last.upper) == sol.stats.bracket
    assert last.lower <= sol.value <= last.upper
    assert solves_needed(trace, sol.settings.tol_for("evar")) == len(trace)  # it stops when the tolerance is met


def _dense_brackets(grid, sol):
    """The EVaR bracket after every prefix of the solves: the search rerun with max_solves = k for each k."""
    e = ssprisk.solve(grid.ssp, "e")
    j0 = float(e.J[grid.ssp.start])
    recorded = {
        b: ERMResult(b, up, lo, up, np.empty(0), np.empty(0, int), ILL_POSED if lo == np.inf else OPTIMAL, "")
        for b, lo, up in sol.stats.beta_points
    }
    out = {}
    for k in range(5, len(recorded) + 1):
        r = evar_search(lambda b, w: recorded[b], j0 * (1 - e.stats.error_bound), 0.3, 1 / j0, tol=0.0, max_solves=k)
        out[k] = (r.lower, r.upper)
    return out


def test_the_trace_brackets_are_those_after_every_prefix_of_the_solves(evar_4x5):
    grid, sol, trace = evar_4x5
    dense = _dense_brackets(grid, sol)
    done = trace.dropna(subset=["upper"])
    assert len(done) >= 10 and done.index[0] == 5 and done.index[-1] == len(trace)
    for k, row in done.iterrows():
        assert (row.lower, row.upper) == pytest.approx(dense[k], rel=1e-15)
    widths = {k: (up - lo) / abs(up) for k, (lo, up) in dense.items()}
    for tol in (1e-3, 1e-4):  # the trace's tols: the first solve that reaches them, exactly
        assert solves_needed(trace, tol) == min((k for k, w in widths.items() if w <= tol), default=None)
    ks = sorted(widths)
    assert all(widths[b] <= widths[a] for a, b in itertools.pairwise(ks))  # the bracket only closes
    finite = np.isfinite(trace.erm_upper)
    assert (trace.erm_lower[finite] <= trace.erm_upper[finite]).all()


def test_a_bracket_of_another_solve_is_refused(evar_4x5):
    grid, sol, _ = evar_4x5
    moved = dataclasses.replace(sol.stats, bracket=(sol.stats.bracket[0], sol.stats.bracket[1] * 2))
    with pytest.raises(ValueError, match="does not end"):
        bracket_trace(grid.ssp, dataclasses.replace(sol, stats=moved))
    with pytest.raises(ValueError, match="static EVaR"):
        bracket_trace(grid.ssp, ssprisk.solve_static(grid.ssp, "cvar:0.3"))


def test_the_bracket_figure_names_the_solves_each_tolerance_needs(evar_4x5):
    _, _, trace = evar_4x5
    fig = fig_evar_bracket(trace, tols=(1e-3, 1e-4))
    labels = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    for tol in (1e-3, 1e-4):
        n = solves_needed(trace, tol)
        assert any(f"tol {tol:g}: after {n} solves" in s for s in labels)
