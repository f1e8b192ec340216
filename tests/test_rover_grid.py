"""Tests of the rover grid world (rover.py)."""

import numpy as np
import pytest

import ssprisk
from ssprisk import CVaR, EVaR, Expectation, solve
from ssprisk.rover.grid import PAPER_SEEDS, PAPER_SIZES, PAPER_UNCERTAIN, RoverGrid, paper_grid


@pytest.mark.parametrize("model", ["uniform", "lateral"])
@pytest.mark.parametrize("size", PAPER_SIZES)
def test_rows_stochastic_goal_absorbs(size, model):
    g = paper_grid(*size, slip_model=model)
    P, cost = g.ssp.to_dense()
    np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-12)
    goal = g.ssp.goal
    assert np.all(P[:, goal, goal] == 1.0) and np.all(cost[goal] == 0)
    assert g.ssp.start == 0 and goal == size[0] * size[1] - 1


def test_transition_probabilities_by_hand():
    g = RoverGrid(3, 3, slip=0.3, obstacle_fraction=0.0)
    P, _ = g.ssp.to_dense()
    centre = g.state(1, 1)
    east, west, north, south = g.state(1, 2), g.state(1, 0), g.state(2, 1), g.state(0, 1)
    # uniform: intended 0.7, the other three 0.1 each
    assert P[0, centre, east] == pytest.approx(0.7)
    for t in (west, north, south):
        assert P[0, centre, t] == pytest.approx(0.1)
    # corner (0, 0): W and S bump into the walls and stay
    assert P[1, 0, 0] == pytest.approx(0.7 + 0.1)  # W intended (stays) + S slip (stays)
    lat = RoverGrid(3, 3, slip=0.3, obstacle_fraction=0.0, slip_model="lateral")
    Pl, _ = lat.ssp.to_dense()
    assert Pl[0, centre, east] == pytest.approx(0.7)
    assert Pl[0, centre, north] == pytest.approx(0.15) and Pl[0, centre, south] == pytest.approx(0.15)
    assert Pl[0, centre, west] == 0.0


def test_costs_by_cell_type():
    g = paper_grid(4, 5)
    c = g.ssp.cost[:, 0]
    assert np.all(c[g.obstacles] == 5.0) and c[g.ssp.goal] == 0.0
    free = np.setdiff1d(np.arange(20), np.r_[g.obstacles, g.ssp.goal])
    assert np.all(c[free] == 1.0)


@pytest.mark.parametrize("size", PAPER_SIZES)
def test_paper_layouts_are_fixed_and_have_free_path(size):
    a, b = paper_grid(*size), paper_grid(*size)
    np.testing.assert_array_equal(a.obstacles, b.obstacles)
    np.testing.assert_array_equal(a.uncertain, b.uncertain)
    assert a.has_free_path()
    M, N = size
    assert len(a.obstacles) == round(0.25 * M * N) and len(a.uncertain) == PAPER_UNCERTAIN[size]
    assert a.ssp.start not in a.obstacles and a.ssp.goal not in a.obstacles


def test_deterministic_grid_has_hand_checkable_value():
    # no obstacles, no slip: the shortest path has (M-1)+(N-1) steps of cost 1, for every measure
    g = RoverGrid(4, 5, slip=0.0, obstacle_fraction=0.0)
    for r in (Expectation(), CVaR(0.3), EVaR(0.3), ssprisk.WorstCase()):
        assert solve(g.ssp, r).value_at() == pytest.approx(3 + 4)
    # an obstacle wall with one gap forces a detour; going through costs 5
    obs = [(1, c) for c in range(4)]  # row 1 blocked except column 4
    g = RoverGrid(3, 5, slip=0.0, obstacles=obs)
    # path: right along row 0 to col 4 (4), up two rows (2) = 6 steps, cheaper than a 5-cost obstacle
    assert solve(g.ssp, Expectation()).value_at() == pytest.approx(6.0)


def test_sample_map_displacement_statistics():
    g = paper_grid(10, 20)
    rng = np.random.default_rng(0)
    n = 20_000
    maps = g.sample_maps(n, rng)
    certain = np.setdiff1d(g.obstacles, g.uncertain)
    assert maps[:, certain].all()
    for u in g.uncertain:
        stayed = maps[:, u].mean()
        # stays w.p. 0.8 (plus the small chance another obstacle lands there)
        assert abs(stayed - 0.8) < 0.02
    # obstacles never land on the start or the goal
    assert not maps[:, g.ssp.start].any() and not maps[:, g.ssp.goal].any()

    # a moved obstacle lands uniformly on its in-grid neighbours
    h = RoverGrid(5, 5, obstacles=[(2, 2)], uncertain=[(2, 2)])
    maps = h.sample_maps(n, np.random.default_rng(1))
    centre = h.state(2, 2)
    nb = [h.state(2, 3), h.state(2, 1), h.state(3, 2), h.state(1, 2)]
    moved = ~maps[:, centre]
    assert abs(moved.mean() - 0.2) < 0.01
    assert np.all(maps.sum(axis=1) == 1)  # exactly one obstacle, somewhere
    frac = maps[moved][:, nb].mean(axis=0)
    assert np.all(np.abs(frac - 0.25) < 0.03)
    # next to the start, the start is never a landing cell
    k = RoverGrid(3, 3, obstacles=[(0, 1)], uncertain=[(0, 1)])
    assert not k.sample_maps(5000, np.random.default_rng(2))[:, k.ssp.start].any()


def test_render_and_coords():
    g = paper_grid(4, 5)
    txt = g.render()
    assert txt.splitlines()[0].endswith("G") and txt.splitlines()[-1].startswith("[S]")
    assert len(txt.splitlines()) == 4 and "→" in g.render(np.zeros(20, dtype=int))
    # the start keeps its brackets under a policy's arrow; the legend names every symbol
    with_policy = g.render(np.zeros(20, dtype=int), legend=True).splitlines()
    assert with_policy[-2].startswith("[→]") and len(with_policy) == 5
    assert all(sym in with_policy[-1] for sym in ("# obstacle", "? uncertain", "G goal", "[ ] the start"))
    assert g.coords(g.state(2, 3)) == (2, 3)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"M": 0, "N": 3}, "positive integer"),
        ({"M": 1, "N": 1}, "at least two cells"),
        ({"M": 3, "N": 3, "slip": 1.0}, "slip"),
        ({"M": 3, "N": 3, "slip_model": "wind"}, "slip_model"),
        ({"M": 3, "N": 3, "n_uncertain": 99}, "n_uncertain"),
        ({"M": 3, "N": 3, "costs": (1, 5, 2)}, "cost-free"),
        ({"M": 3, "N": 3, "obstacles": [(0, 0)]}, "start or the goal"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RoverGrid(**kwargs)


def test_paper_grid_unknown_size():
    with pytest.raises(ValueError, match="Table 1 has grids"):
        paper_grid(5, 5)


def test_walled_in_cells_leave_the_start_certified():
    # Table 1's 10x10 map with wall obstacles: ten free cells are enclosed, the start never reaches them
    g = RoverGrid(10, 10, seed=PAPER_SEEDS[(10, 10)], n_uncertain=4, obstacle_mode="wall", collision_cost=5.0)
    sol = ssprisk.solve(g.ssp, "e")
    walled = [6, 7, 8, 9, 17, 18, 19, 28, 29, 39]
    assert sol.status == "optimal" and np.isfinite(sol.value_at())
    assert sol.infinite_states.tolist() == walled
    # the walled cells' support cannot include the start's reachable set: removing them changes nothing
    cert = ssprisk.robust_certificate(g.ssp, "e")
    assert cert.start_finite and not cert.reachable[walled].any()
