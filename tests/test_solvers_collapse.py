"""Zero-cost end components collapsed (solvers/collapse.py): certified values where zero-cost actions
cycle, against closed forms, Storm, and the best of every stationary policy."""

import itertools
import warnings
from pathlib import Path

import numpy as np
import pytest
import stormpy.examples.files as files
from test_io_storm import storm_rmin

import ssprisk
from ssprisk import CVaR, EVaR, Expectation, WorstCase, solve, status
from ssprisk.operators.graph import zero_cost_components
from ssprisk.solvers.collapse import components_to_collapse, quotient

DATA = Path(__file__).parent / "data"
METHODS = ("newton", "pi", "vi", "dcp")


def swap_or_exit() -> ssprisk.SSP:
    """The issue's model: states 0 and 1 swap forever at cost 0; action 1 of state 0 reaches the
    goal 2 at cost 1. J*(0) = J*(1) = 1, though J = 0 solves the Bellman equation too."""
    P = np.zeros((2, 3, 3))
    P[0, 0, 1] = P[1, 0, 2] = 1.0
    P[:, 1, 0] = 1.0
    P[:, 2, 2] = 1.0
    return ssprisk.SSP.from_dense(P, cost=[[0, 1], [0, 0], [0, 0]], goal=2, start=0)


@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.7), EVaR(0.7), WorstCase()], ids=lambda r: r.name)
@pytest.mark.parametrize("method", METHODS)
def test_the_issues_zero_cost_swap_is_certified_by_every_method(risk, method):
    if method == "dcp" and isinstance(risk, WorstCase):
        pytest.skip("the DCPs are built for E, CVaR and EVaR")
    sol = solve(swap_or_exit(), risk, method=method)  # raised ConvergenceError before the collapse
    assert sol.status == status.OPTIMAL and "collapsed" in sol.message
    np.testing.assert_allclose(sol.J, [1.0, 1.0, 0.0], rtol=1e-9)
    assert sol.policy[0] == 1 and sol.policy[1] == 0  # state 1 swaps to 0, which exits


def test_the_components_are_the_maximal_end_components():
    comp, internal = zero_cost_components(swap_or_exit())
    assert comp.tolist() == [0, 0, -1]
    assert internal.tolist() == [[True, False], [True, True], [False, False]]
    # 0 -> 1 -> 2 -> 0 for free, plus a free pair of 2 that may leave: one component, that pair is an exit
    succ = np.array([[[1, 1], [3, 3]], [[2, 2], [3, 3]], [[0, 0], [0, 3]], [[3, 3], [3, 3]]])
    prob = np.array([[[1, 0], [1, 0]], [[1, 0], [1, 0]], [[1, 0], [0.5, 0.5]], [[1, 0], [1, 0]]], float)
    ssp = ssprisk.SSP(succ, prob, [[0, 1], [0, 1], [0, 0], [0, 0]], goal=3, start=0)
    comp, internal = zero_cost_components(ssp)
    assert comp.tolist() == [0, 0, 0, -1] and not internal[2, 1]


def test_a_prism_model_with_a_zero_reward_end_component_matches_storm_and_closed_forms():
    path = DATA / "zero_reward_cycle.nm"
    _, ref = storm_rmin(path, reward="cost", target="goal")
    ssp = ssprisk.from_prism(path, reward="cost", target="goal")
    # closed forms: exit at 0 (cost 1, fails w.p. 0.4 into fix, cost 2) or at 2 (cost 3, fails w.p. 0.1)
    e = min((1 + 0.4 * 2) / 0.6, (3 + 0.1 * 2) / 0.9)
    cvar = min((1 + 0.4 / 0.7 * 2) / (1 - 0.4 / 0.7), (3 + 0.1 / 0.7 * 2) / (1 - 0.1 / 0.7))
    for method in METHODS:
        sol_e = solve(ssp, Expectation(), method=method)
        assert sol_e.status == status.OPTIMAL
        np.testing.assert_allclose(sol_e.J, ref, rtol=1e-9 if method != "dcp" else 1e-5)
        assert sol_e.value_at() == pytest.approx(e, rel=1e-9 if method != "dcp" else 1e-5)
        sol_c = solve(ssp, CVaR(0.7), method=method)
        assert sol_c.status == status.OPTIMAL and sol_c.value_at() == pytest.approx(cvar, rel=1e-5)


def test_firewires_time_sending_is_certified_and_matches_storm():
    # zero-reward choices that cycle without an end component: the free-run bound needs ~1,200 sweeps
    args = dict(constants="delay=3,fast=0.5", reward="time_sending", target="elected")
    _, ref = storm_rmin(files.prism_mdp_firewire, **args)
    ssp = ssprisk.from_prism(files.prism_mdp_firewire, **args)
    sol = solve(ssp, Expectation())
    assert sol.status == status.OPTIMAL and np.array_equal(sol.J, ref)


def _random_component_model(seed: int) -> ssprisk.SSP:
    """Six states in two clusters, {0, 1, 2} and {3, 4}, whose action 0 moves within the cluster
    for free; action 1 costs 1-5 and reaches the goal 6 with probability 0.3-0.9; state 5 has
    two costly actions."""
    rng = np.random.default_rng(seed)
    S, G = 7, 6
    succ, prob, cost = np.zeros((S, 2, 2), int), np.zeros((S, 2, 2)), np.zeros((S, 2))
    for cluster in ([0, 1, 2], [3, 4]):
        for s in cluster:
            succ[s, 0] = rng.choice([t for t in cluster if t != s]), rng.choice(cluster)
            prob[s, 0] = [0.5, 0.5] if rng.random() < 0.5 else [1.0, 0.0]
    succ[5, 0], prob[5, 0], cost[5, 0] = [rng.integers(0, 5), G], [0.5, 0.5], rng.uniform(1, 3)
    for s in range(6):
        p = rng.uniform(0.3, 0.9)
        succ[s, 1], prob[s, 1], cost[s, 1] = [rng.integers(0, S), G], [1 - p, p], rng.uniform(1, 5)
    succ[G], prob[G] = G, [1.0, 0.0]
    return ssprisk.SSP(succ, prob, cost, goal=G, start=int(rng.integers(0, 6)))


def _best_stationary(ssp: ssprisk.SSP, risk) -> np.ndarray:
    """The pointwise best value of the stationary policies whose value is certified (the improper
    ones, zero-cost loops included, are not), each evaluated exactly."""
    best = np.full(ssp.n_states, np.inf)
    free = np.flatnonzero(~ssp.is_goal)
    for acts in itertools.product(range(ssp.n_actions), repeat=free.size):
        policy = np.zeros(ssp.n_states, int)
        policy[free] = acts
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ssprisk.ConvergenceWarning)
            sol = ssprisk.evaluate_policy(ssp, risk, policy, on_failure="return")
        if sol.status == status.OPTIMAL:
            best = np.minimum(best, sol.J)
    return best


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.7), EVaR(0.7)], ids=lambda r: r.name)
def test_collapsed_values_are_the_best_robustly_proper_stationary_policy(seed, risk):
    ssp = _random_component_model(seed)
    _, comp, _ = components_to_collapse(ssp, risk)
    assert comp.max() >= 0  # the model has zero-cost end components to collapse
    sol = solve(ssp, risk)
    assert sol.status == status.OPTIMAL and "collapsed" in sol.message
    np.testing.assert_allclose(sol.J, _best_stationary(ssp, risk), rtol=1e-9)
    # the expanded policy is robustly proper, and its exact value is the answer
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ssprisk.ConvergenceWarning)  # about solving, not this evaluation
        check = ssprisk.evaluate_policy(ssp, risk, sol.policy)
    assert check.status == status.OPTIMAL
    np.testing.assert_allclose(check.J, sol.J, rtol=1e-9)


def test_a_component_the_adversary_can_split_is_left_uncertified_not_wrong():
    # state 0's free move 0.8 -> 1, 0.2 -> 2: CVaR_0.4 can hold the mass at 1, so 0 cannot be
    # navigated to 2's cheap exit; the component stays, and the answer says it is not certified
    succ = np.array([[[1, 2], [3, 3]], [[0, 0], [3, 3]], [[0, 0], [3, 3]], [[3, 3], [3, 3]]])
    prob = np.array([[[0.8, 0.2], [1, 0]], [[1, 0], [1, 0]], [[1, 0], [1, 0]], [[1, 0], [1, 0]]], float)
    ssp = ssprisk.SSP(succ, prob, [[0, 10], [0, 10], [0, 1], [0, 0]], goal=3, start=0)
    Q = quotient(ssp, *zero_cost_components(ssp))
    assert Q.groups.tolist() == [0, 3, 4, 5, 7]  # 0 holds the three exits; 1 and 2 step to it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ssprisk.ConvergenceWarning)
        sol = solve(ssp, CVaR(0.4), on_failure="return")
    assert sol.status != status.OPTIMAL
    assert solve(ssp, CVaR(0.9)).status == status.OPTIMAL  # a milder adversary cannot: collapsed, certified
