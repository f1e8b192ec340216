"""Tests of the Monte Carlo robustness test (simulate.py)."""

import numpy as np
import pytest

from ssprisk import SSP, CVaR, Expectation, solve
from ssprisk.montecarlo import simulate, wilson_interval
from ssprisk.rover.analyses import exact_failure_probability
from ssprisk.rover.grid import RoverGrid, paper_grid


@pytest.mark.parametrize("k,n", [(39, 100), (1, 50), (500, 1000)])
def test_wilson_interval_solves_the_score_equation(k, n):
    # the Wilson bounds are the roots p of (k/n - p)^2 = z^2 p (1 - p) / n
    z = 1.959963984540054
    for p in wilson_interval(k, n):
        assert (k / n - p) ** 2 == pytest.approx(z * z * p * (1 - p) / n, rel=1e-9)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0


@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.3)], ids=lambda r: r.name)
@pytest.mark.parametrize("size", [(4, 5), (10, 10)])
def test_monte_carlo_agrees_with_exact_failure(size, risk):
    g = paper_grid(*size)
    pol = solve(g.ssp, risk).policy
    mc = simulate(g, pol, runs=4000, seed=3, progress=False)
    # the plain count and the Rao-Blackwellized estimate agree within their uncertainty
    lo, hi = mc.ci
    assert lo - 4 * mc.exact_failure_se <= mc.exact_failure <= hi + 4 * mc.exact_failure_se
    se_mc = np.sqrt(mc.failure_rate * (1 - mc.failure_rate) / mc.n_runs)
    assert lo <= mc.failure_rate <= hi
    if 0 < mc.failure_rate < 1:
        assert mc.exact_failure_se <= se_mc  # variance reduction
    assert mc.costs.shape == mc.lengths.shape == (4000,)
    assert set(np.unique(mc.outcome)) <= {-1, 0, 1}


def test_exact_failure_on_nominal_map_matches_simulation_without_uncertainty():
    g = RoverGrid(4, 5, seed=3, n_uncertain=0, slip=0.2)
    pol = solve(g.ssp, Expectation()).policy
    p = exact_failure_probability(g, pol)
    mc = simulate(g, pol, runs=20_000, seed=1, progress=False)
    assert mc.exact_failure == pytest.approx(p, abs=1e-12)  # a single map: no randomness in the RB estimate
    assert mc.ci[0] - 0.005 <= p <= mc.ci[1] + 0.005


def test_no_obstacles_never_fails_and_deterministic_length():
    g = RoverGrid(3, 4, slip=0.0, obstacle_fraction=0.0)
    pol = solve(g.ssp, Expectation()).policy
    mc = simulate(g, pol, runs=50, seed=0, progress=False)
    assert mc.failure_rate == 0.0 and mc.timeout_rate == 0.0 and np.all(mc.lengths == 5)
    assert exact_failure_probability(g, pol) == 0.0


def test_timeouts_are_reported_separately():
    g = RoverGrid(3, 4, slip=0.0, obstacle_fraction=0.0)
    pol = np.ones(12, dtype=int)  # always West: never reaches the goal
    mc = simulate(g, pol, runs=20, seed=0, max_steps=30, exact=False, progress=False)
    assert mc.timeout_rate == 1.0 and mc.failure_rate == 0.0 and np.isnan(mc.exact_failure)
    # the exact failure probability of a policy that loops forever is 0, not a singular solve
    assert exact_failure_probability(g, pol) == 0.0
    assert simulate(g, pol, runs=20, seed=0, max_steps=30, progress=False).exact_failure == 0.0


def test_simulation_is_reproducible():
    g = paper_grid(4, 5)
    pol = solve(g.ssp, CVaR(0.7)).policy
    a = simulate(g, pol, runs=300, seed=5, progress=False)
    b = simulate(g, pol, runs=300, seed=5, progress=False)
    np.testing.assert_array_equal(a.outcome, b.outcome)
    assert a.exact_failure == b.exact_failure


def test_bad_arguments():
    g = paper_grid(4, 5)
    with pytest.raises(ValueError, match="runs"):
        simulate(g, np.zeros(20, int), runs=0)
    with pytest.raises(ValueError, match="policy"):
        simulate(g, np.zeros(3, int))


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"runs": 1.7}, TypeError, "runs must be a positive integer"),
        ({"runs": True}, TypeError, "runs must be a positive integer"),
        ({"max_steps": float("inf")}, TypeError, "finite step cap"),
        ({"max_steps": 0}, ValueError, "max_steps must be >= 1"),
    ],
)
def test_bad_options_are_named(kwargs, exc, match):
    g = paper_grid(4, 5)
    with pytest.raises(exc, match=match):
        simulate(g, np.zeros(20, int), **kwargs)


def test_simulate_needs_a_model():
    with pytest.raises(TypeError, match="model must be a RoverGrid or an SSP"):
        simulate("grid", np.zeros(20, int))
    with pytest.raises(ValueError, match="realized obstacles"):
        simulate(paper_grid(4, 5), np.zeros(20, int), failure=[3])


# ----------------------------------------------------------------------------- general SSP rollouts
def dead_end_model():
    # state 0: the goal (1) or a dead end (2) with probability 1/2 each, at cost 1
    succ = np.array([[[1, 2]], [[1, 1]], [[2, 2]]])
    prob = np.array([[[0.5, 0.5]], [[1.0, 0.0]], [[1.0, 0.0]]])
    return SSP(succ, prob, [1.0, 0.0, 1.0], goal=1, start=0)


def test_rollouts_on_an_ssp_with_failure_states():
    ssp = dead_end_model()
    mc = simulate(ssp, [0, 0, 0], runs=20_000, seed=1, failure=[2], progress=False)
    assert mc.exact_failure == pytest.approx(0.5) and mc.exact_goal == pytest.approx(0.5)
    assert mc.ci[0] <= 0.5 <= mc.ci[1] and mc.goal_ci[0] <= 0.5 <= mc.goal_ci[1]
    assert mc.timeout_rate == 0.0 and np.all(mc.lengths == 1) and np.all(mc.costs == 1.0)


def test_runs_that_cannot_end_stop_at_once():
    ssp = dead_end_model()  # no failure states: the dead end is a closed class
    mc = simulate(ssp, [0, 0, 0], runs=10_000, seed=2, progress=False)
    assert mc.exact_goal == pytest.approx(0.5) and mc.exact_failure == 0.0
    assert mc.timeout_ci[0] <= 0.5 <= mc.timeout_ci[1]
    assert mc.lengths.max() == 1  # stopped on entering the dead end, not at the step cap
    # a policy that never leaves its start: every run ends at once as a time-out
    loop = SSP(np.array([[[0], [1]], [[1], [1]]]), np.ones((2, 2, 1)), [[1.0, 1.0], [0.0, 0.0]], goal=1, start=0)
    mc = simulate(loop, [0, 0], runs=50, seed=0, max_steps=10**9, progress=False)
    assert mc.timeout_rate == 1.0 and mc.lengths.max() == 0


def test_rollouts_pay_the_outcome_costs():
    succ = np.array([[[1, 1]], [[1, 1]]])
    prob = np.array([[[0.5, 0.5]], [[1.0, 0.0]]])
    ssp = SSP(succ, prob, [1.0, 0.0], goal=1, start=0, outcome_cost=np.array([[[0.0, 10.0]], [[0.0, 0.0]]]))
    mc = simulate(ssp, [0, 0], runs=20_000, seed=3, progress=False)
    assert set(np.unique(mc.costs)) == {1.0, 11.0} and abs(mc.costs.mean() - 6.0) < 0.2
    assert mc.goal_rate == 1.0 and mc.exact_goal == pytest.approx(1.0)
