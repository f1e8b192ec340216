"""The per-cell maps of ssprisk.paper.value_maps: the right value in the right cell, visits that
add up to the chain's cost, and figures that name their quantities."""

import dataclasses

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.colors import LogNorm
from matplotlib.text import Text

import ssprisk
from ssprisk.paper import style, value_maps
from ssprisk.rover.grid import RoverGrid, paper_grid

pytestmark = pytest.mark.usefixtures("close_figures")  # tests/conftest.py


@pytest.fixture(scope="module")
def grid():
    return paper_grid(4, 5)


def dense_visits(ssp, policy, kernel_prob=None):
    """Expected visits before the goal from the start, by a dense solve of x (I - P) = e_s0."""
    succ, prob = ssp.policy_kernel(policy)
    prob = prob if kernel_prob is None else kernel_prob
    S = ssp.n_states
    P = np.zeros((S, S))
    np.add.at(P, (np.repeat(np.arange(S), succ.shape[1]), succ.ravel()), prob.ravel())
    live = ~ssp.is_goal
    e = np.zeros(S)
    e[ssp.start] = 1.0
    x = np.zeros(S)
    x[live] = np.linalg.solve((np.eye(S) - P)[np.ix_(live, live)].T, e[live])
    return x


def all_texts(fig):
    return [t for t in fig.findobj(Text) if t.get_text() and t.get_visible()]


def test_each_cell_shows_its_states_value_row_zero_at_the_bottom(grid):
    values = np.arange(grid.n_states, dtype=float) + 1.0
    ax = value_maps.plot_cell_values(grid, values, label="x")
    image = ax.images[0]
    assert image.origin == "lower"
    data = np.ma.getdata(image.get_array())
    for s in range(grid.n_states):
        row, col = divmod(s, grid.N)
        assert data[row, col] == values[s]


def test_obstacles_are_hatched_by_kind_and_infinite_values_lettered(grid):
    values = np.ones(grid.n_states)
    free = np.setdiff1d(np.arange(grid.n_states), [*grid.obstacles, grid.start_state, grid.goal_state])
    values[free[0]] = np.inf
    ax = value_maps.plot_cell_values(grid, values)
    hatches = [p.get_hatch() for p in ax.patches]
    n_uncertain = len(grid.uncertain)
    assert hatches.count("....") == n_uncertain
    assert hatches.count("////") == len(grid.obstacles) - n_uncertain
    letters = {t.get_text(): t.get_position() for t in ax.texts}
    assert letters["∞"] == tuple(reversed(divmod(int(free[0]), grid.N)))
    assert letters["S"] == (0, 0) and letters["G"] == (grid.N - 1, grid.M - 1)
    assert np.ma.getmaskarray(ax.images[0].get_array()).ravel()[free[0]]  # drawn as "no value"


def test_a_log_scale_leaves_the_goal_without_a_value(grid):
    J = ssprisk.solve(grid.ssp, "e").J
    ax = value_maps.plot_cell_values(grid, J, norm=LogNorm(1.0, J.max()))
    mask = np.ma.getmaskarray(ax.images[0].get_array()).ravel()
    assert mask[grid.goal_state] and mask.sum() == 1


def test_values_of_the_wrong_shape_are_refused(grid):
    with pytest.raises(ValueError, match=r"shape \(20,\)"):
        value_maps.plot_cell_values(grid, np.ones(grid.n_states - 1))


def test_the_nominal_occupancy_is_the_expected_visits_of_the_policy(grid):
    sol = ssprisk.solve(grid.ssp, "cvar:0.3")
    nominal, _ = value_maps.occupancies(grid, "cvar:0.3", sol)
    np.testing.assert_allclose(nominal.occupancy, dense_visits(grid.ssp, sol.policy), rtol=1e-10, atol=1e-12)
    assert nominal.horizon == pytest.approx(nominal.occupancy.sum())


@pytest.mark.parametrize("spec", ["e", "cvar:0.7", "cvar:0.3", "evar:0.7"])
def test_the_worst_case_chain_pays_exactly_the_nested_value(grid, spec):
    # nested risk is a robust MDP: J*(s0) is the expected total cost under the worst-case kernels
    sol = ssprisk.solve(grid.ssp, spec)
    nominal, worst = value_maps.occupancies(grid, spec, sol)
    step_cost = grid.ssp.cost[np.arange(grid.n_states), sol.policy]
    assert worst.occupancy @ step_cost == pytest.approx(sol.value_at(), rel=1e-8)
    assert nominal.occupancy @ step_cost == pytest.approx(ssprisk.evaluate_policy(grid.ssp, "e", sol.policy).value_at())


def test_value_map_has_one_labelled_panel_per_measure_and_marks_uncertified_values():
    grid = RoverGrid(3, 4, seed=1, n_uncertain=1)
    risks = ["e", "cvar:0.3"]
    sols = [ssprisk.solve(grid.ssp, r) for r in risks]
    sols[1] = dataclasses.replace(sols[1], status="optimal_inaccurate")
    fig = value_maps.fig_value_map(grid, risks, solutions=sols)
    maps = [ax for ax in fig.axes if ax.images and ax.get_title()]
    assert [ax.get_title().split(":")[0] for ax in maps] == ["E", "CVaR_0.3"]
    assert "not certified: optimal_inaccurate" in maps[1].get_title()
    bars = [ax for ax in fig.axes if ax not in maps]
    assert len(bars) == 2 and all("cost" in ax.get_ylabel() for ax in bars)
    assert min(t.get_fontsize() for t in all_texts(fig)) >= style.MIN_FONT
    with pytest.raises(ValueError, match="2 measures but 1 solutions"):
        value_maps.fig_value_map(grid, risks, solutions=sols[:1])


def test_occupancy_figure_shares_one_scale_and_names_the_horizons(grid):
    fig = value_maps.fig_occupancy(grid, "cvar:0.3")
    maps = [ax for ax in fig.axes if ax.images and ax.get_title()]
    assert len(maps) == 2
    norms = [ax.images[0].norm for ax in maps]
    assert norms[0] is norms[1] and isinstance(norms[0], LogNorm)
    nominal, worst = value_maps.occupancies(grid, "cvar:0.3")
    assert f"{nominal.horizon:,.1f} steps" in maps[0].get_title()
    assert f"{worst.horizon:,.4g} steps" in maps[1].get_title()
    (bar,) = [ax for ax in fig.axes if ax not in maps]
    assert "steps" in bar.get_ylabel()
    assert min(t.get_fontsize() for t in all_texts(fig)) >= style.MIN_FONT


def test_occupancy_of_a_given_solution_follows_its_policy_and_says_so(grid):
    sol = ssprisk.solve(grid.ssp, "e")
    fig = value_maps.fig_occupancy(grid, "cvar:0.3", solution=sol)
    assert "the policy of the given E solution" in fig.get_suptitle()
    _, worst = value_maps.occupancies(grid, "cvar:0.3", sol)
    maps = [ax for ax in fig.axes if ax.images and ax.get_title()]
    np.testing.assert_array_equal(np.ma.getdata(maps[1].images[0].get_array()).ravel(), worst.occupancy)


def test_the_worst_case_of_another_measures_policy_uses_its_own_nested_value():
    # the E-optimal policy's worst case under CVaR_0.3 is the worst case of its CVaR_0.3 value, not of J_E
    from ssprisk.rover.analyses import worst_case_chain

    grid = ssprisk.rover.paper_grid(4, 5)
    e = ssprisk.solve(grid.ssp, "e")
    own = ssprisk.evaluate_policy(grid.ssp, "cvar:0.3", e.policy)
    given = worst_case_chain(grid, ssprisk.CVaR(0.3), e)
    direct = worst_case_chain(grid, ssprisk.CVaR(0.3), own)
    np.testing.assert_allclose(given.occupancy, direct.occupancy, rtol=1e-12)
    # and the expected cost along that chain is the policy's CVaR_0.3 value (the robust MDP's value)
    assert float(given.occupancy @ grid.ssp.cost[np.arange(grid.ssp.n_states), e.policy]) == pytest.approx(
        own.value_at(), rel=1e-8
    )
