"""The compiled risk-neutral pipeline (ssprisk.solvers.topological, ssprisk.kernels.topological).

Checked against independent methods: Newton and policy iteration with sparse LU evaluations
(the general path), brute force over the deterministic policies, scipy's strongly connected
components, and closed forms.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

import ssprisk
from ssprisk import Expectation, solve, status
from ssprisk.model.examples import random_ssp
from ssprisk.rover.grid import RoverGrid
from ssprisk.solvers import topological as topo
from ssprisk.solvers.topological import topological
from tests.conftest import varied_widths


def _dense(P, cost, goal=None, start=0, **kw):
    P = np.asarray(P, float).transpose(1, 0, 2)  # written as P[s, a, s'], from_dense takes P[a, s, s']
    return ssprisk.SSP.from_dense(P, cost, goal=P.shape[-1] - 1 if goal is None else goal, start=start, **kw)


def _random_cyclic(seed: int, S: int = 12, A: int = 3, free: float = 0.0) -> ssprisk.SSP:
    """Random transitions between all states (large components), a goal reachable from each pair
    with probability 0.05-0.4, costs 0.5-3 (a fraction ``free`` of the pairs costs nothing but
    always moves to a later state, so free runs are finite)."""
    rng = np.random.default_rng(seed)
    G = S - 1
    P = np.zeros((S, A, S))
    cost = rng.uniform(0.5, 3.0, (S, A))
    for s in range(G):
        for a in range(A):
            if rng.random() < free:
                later = rng.choice(np.arange(s + 1, S), size=min(2, S - s - 1), replace=False)
                P[s, a, later] = rng.dirichlet(np.ones(later.size))
                cost[s, a] = 0.0
                continue
            k = rng.integers(1, 4)
            to = rng.choice(G, size=k, replace=False)
            exit_p = rng.uniform(0.05, 0.4)
            P[s, a, to] = (1 - exit_p) * rng.dirichlet(np.ones(k))
            P[s, a, G] += exit_p
    P[G, :, G] = 1.0
    cost[G] = 0.0
    return ssprisk.SSP.from_dense(P.transpose(1, 0, 2), cost, goal=G, start=0)


def _check_against_newton(ssp):
    sol = solve(ssp, "E")
    ref = solve(ssp, "E", method="newton")
    assert sol.method == "topological" and sol.stats.methods == ("topological",)
    assert sol.status == status.OPTIMAL and sol.stats.error_bound <= 1e-8
    # both are certified to their bounds: they agree within the sum
    scale = np.maximum(np.abs(ref.J), 1.0)
    assert np.all(np.abs(sol.J - ref.J) <= (sol.stats.error_bound + ref.stats.error_bound) * scale + 1e-15 * scale)
    # the greedy policy's exact value is the optimum (ties may pick another optimal action)
    ev = ssprisk.evaluate_policy(ssp, "E", sol.policy)
    np.testing.assert_allclose(ev.J, ref.J, rtol=1e-10, atol=1e-12)
    return sol


@pytest.mark.parametrize("seed", range(6))
def test_random_acyclic_models_agree_with_newton(seed):
    """random_ssp moves most mass forward: many one-state components, closed forms."""
    _check_against_newton(random_ssp(40, 3, 4, seed=seed))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("free", [0.0, 0.3])
def test_random_cyclic_models_agree_with_newton(seed, free):
    """Large components (dense policy iteration) and free pairs (the free-run form of the bound)."""
    _check_against_newton(_random_cyclic(seed, free=free))


def test_large_component_by_gauss_seidel_agrees_with_newton():
    """A 30x30 rover grid: one component of 899 states, beyond the dense size, iterated."""
    ssp = RoverGrid(30, 30, seed=3).ssp
    sol = _check_against_newton(ssp)
    assert sol.n_iter > 0  # sweeps ran
    assert "Gauss-Seidel" in sol.message


def test_brute_force_on_a_tiny_cyclic_model():
    ssp = _random_cyclic(11, S=5, A=2)
    sol = solve(ssp, "E")
    best = ssprisk.brute_force(ssp, "E")
    np.testing.assert_allclose(sol.J, best.J, rtol=1e-12)


def test_closed_form_of_a_self_loop():
    """J = c / (1 - p) for a state that stays with probability p."""
    ssp = _dense([[[0.8, 0.2]], [[0.0, 1.0]]], [[1.5], [0.0]])
    sol = topological(ssp)
    assert sol.value_at(0) == pytest.approx(1.5 / 0.2, rel=1e-15)
    assert sol.stats.error_bound <= 1e-14


def test_two_cycle_closed_form():
    """0 <-> 1 each with probability q, else the goal: J0 = J1 = c / (1 - q)."""
    q, c = 0.6, 2.0
    P = [[[0, q, 1 - q]], [[q, 0, 1 - q]], [[0, 0, 1]]]
    sol = topological(_dense(P, [[c], [c], [0]]))
    np.testing.assert_allclose(sol.J[:2], c / (1 - q), rtol=1e-14)


def test_outcome_costs_are_expected_step_costs():
    rng = np.random.default_rng(4)
    base = random_ssp(15, 2, 3, seed=4)
    oc = rng.uniform(0, 2, base.succ.shape) * (base.prob > 0)
    oc[base.is_goal] = 0.0
    ssp = ssprisk.SSP(base.succ, base.prob, base.cost, base.goal, base.start, outcome_cost=oc)
    _check_against_newton(ssp)


def test_ragged_storage_and_variable_action_sets():
    avail = np.ones((25, 3), bool)
    avail[3, 1:] = avail[7, 0] = False
    ssp = varied_widths(2, available=avail)
    assert ssp.atom_buckets is not None
    sol = _check_against_newton(ssp)
    assert sol.policy[3] == 0 and sol.policy[7] != 0


def test_row_arrays_list_every_available_pair():
    avail = np.ones((25, 3), bool)
    avail[5, 2] = False
    ssp = varied_widths(1, available=avail)
    rows = ssp.row_arrays
    assert rows.pair.tolist() == np.flatnonzero(avail.ravel()).tolist()
    assert np.array_equal(np.diff(rows.state_ptr), avail.sum(axis=1))
    succ, prob = ssp.succ, ssp.prob
    for r, pair in enumerate(rows.pair):
        s, a = divmod(int(pair), ssp.n_actions)
        atoms = slice(rows.atom_ptr[r], rows.atom_ptr[r + 1])
        keep = prob[s, a] > 0
        order = np.argsort(succ[s, a][keep])
        assert rows.succ[atoms].tolist() == succ[s, a][keep][order].tolist()
        np.testing.assert_array_equal(rows.prob[atoms], prob[s, a][keep][order])
        assert rows.cost[r] == ssp.cost[s, a] and rows.state[r] == s and rows.action[r] == a
    assert not rows.succ.flags.writeable


def test_components_are_strongly_connected_and_in_dependency_order():
    from ssprisk.kernels.topological import components

    for seed in range(5):
        ssp = _random_cyclic(seed, S=30, A=2)
        rows = ssp.row_arrays
        inside = ~ssp.is_goal
        allowed = inside[rows.state].copy()
        ptr, states = components(rows.state_ptr, rows.atom_ptr, rows.succ, allowed, inside)
        comp = np.full(ssp.n_states, -1)
        for c in range(ptr.size - 1):
            comp[states[ptr[c] : ptr[c + 1]]] = c
        edges = [(rows.state[r], t) for r in range(rows.pair.size) if allowed[r]
                 for t in rows.succ[rows.atom_ptr[r]:rows.atom_ptr[r + 1]] if inside[t]]  # fmt: skip
        tail, head = np.array(edges).T
        n, lab = csgraph.connected_components(
            sp.csr_array((np.ones(tail.size), (tail, head)), shape=(ssp.n_states,) * 2), connection="strong"
        )
        # the same partition as scipy's, and every edge goes to the same or an earlier component
        assert ptr.size - 1 == n - int(ssp.is_goal.sum())
        for u, v in itertools.combinations(np.flatnonzero(inside), 2):
            assert (comp[u] == comp[v]) == (lab[u] == lab[v])
        assert np.all(comp[head] <= comp[tail])


def test_infinite_values_hand_over_to_newton():
    """State 1 can only loop: no proper policy; Newton's ill-posed answer and error are kept."""
    P = [[[0.0, 0.5, 0.5]], [[0.0, 1.0, 0.0]], [[0.0, 0.0, 1.0]]]
    ssp = _dense(P, [[1.0], [1.0], [0.0]])
    with pytest.raises(ssprisk.IllPosedError):
        solve(ssp, "E")
    sol = solve(ssp, "E", on_failure="return")
    assert sol.stats.methods[0] == "topological" and sol.status == status.ILL_POSED
    assert np.isinf(sol.J[1]) and np.isinf(sol.J[0])


def test_zero_cost_cycle_is_collapsed_by_newton_path():
    """A free two-cycle (a zero-cost end component): the pipeline declines, solve collapses it."""
    P = np.zeros((3, 2, 3))
    P[0, 0, 1] = P[1, 0, 0] = 1.0  # free moves between 0 and 1
    P[0, 1, 2] = P[1, 1, 2] = 1.0  # costly exits
    P[2, :, 2] = 1.0
    cost = np.array([[0.0, 3.0], [0.0, 2.0], [0.0, 0.0]])
    ssp = ssprisk.SSP.from_dense(P.transpose(1, 0, 2), cost, goal=2, start=0)
    sol = solve(ssp, "E")
    assert sol.stats.methods[0] == "topological" and "newton" in sol.stats.methods
    np.testing.assert_allclose(sol.J[:2], [2.0, 2.0], rtol=1e-12)


def test_budget_exhausted_hands_over_to_newton(monkeypatch):
    ssp = RoverGrid(30, 30, seed=3).ssp
    monkeypatch.setattr(topo, "COMPONENT_SWEEPS", 1)
    monkeypatch.setattr(topo, "EXACT_MAX_ITER", 0)
    sol = solve(ssp, "E")
    assert sol.stats.methods == ("topological", "newton")
    ref = solve(ssp, "E", method="newton")
    np.testing.assert_array_equal(sol.J, ref.J)


def test_options_that_need_newton_skip_the_pipeline():
    ssp = random_ssp(20, 2, 3, seed=1)
    for options in ({"policy0": np.zeros(20, int)}, {"linear_solver": "direct"}, {"check_wellposed": False}):
        sol = solve(ssp, "E", **options)
        assert sol.stats.methods == ("newton",), options
    assert solve(ssp, "E", method="topological", linear_solver="direct").stats.methods == ("newton",)


def test_auto_uses_newton_for_nested_risk_and_topological_rejects_it():
    ssp = random_ssp(20, 2, 3, seed=1)
    assert solve(ssp, "cvar:0.5").stats.methods == ("newton",)
    with pytest.raises(ValueError, match="expectation only"):
        solve(ssp, "cvar:0.5", method="topological")
    with pytest.raises(ValueError, match="expectation only"):
        topological(ssp, "cvar:0.5")


def test_certificate_of_the_pipeline_matches_the_general_one():
    ssp = _random_cyclic(3, free=0.3)
    cert = solve(ssp, "E").certificate
    ref = ssprisk.robust_certificate(ssp, Expectation())
    assert cert.finite and np.array_equal(cert.finite_states, ref.finite_states)
    assert np.array_equal(cert.allowed & ~ssp.is_goal[:, None], ref.allowed & ~ssp.is_goal[:, None])
    assert cert.tau == ref.tau
    # its policy is proper: evaluating it gives a finite, certified value
    assert ssprisk.evaluate_policy(ssp, "E", cert.policy).status == status.OPTIMAL


def test_tol_the_bound_cannot_meet_hands_over():
    """A bound above tol is never reported as optimal by the pipeline: Newton answers."""
    ssp = random_ssp(20, 2, 3, seed=2)
    sol = solve(ssp, "E", tol=1e-300, on_failure="return")
    assert sol.stats.methods[0] == "topological" and len(sol.stats.methods) > 1


def test_slowly_mixing_component_is_solved_exactly(monkeypatch):
    """With one sweep allowed, every large component goes to policy iteration with sparse LU,
    and the loop resumes after it: the same values as Newton, certified."""
    monkeypatch.setattr(topo, "COMPONENT_SWEEPS", 1)
    monkeypatch.setattr(topo, "DENSE_STATES", 1)
    ssp = _random_cyclic(5, S=40, A=3, free=0.2)
    sol = _check_against_newton(ssp)
    assert sol.stats.linear.solves >= 2 and "sparse LU" in sol.message


def test_grid_like_components_go_to_newton(monkeypatch):
    """A grid world's component from AMG_MIN_UNKNOWNS states on is left to Newton (lowered here)."""
    monkeypatch.setattr(topo, "AMG_MIN_UNKNOWNS", 100)
    ssp = RoverGrid(12, 12, seed=2).ssp
    sol = solve(ssp, "E")
    assert sol.stats.methods == ("topological", "newton")
    monkeypatch.setattr(topo, "MAX_STATES", 50)
    monkeypatch.setattr(topo, "AMG_MIN_UNKNOWNS", 10**9)
    assert solve(ssp, "E").stats.methods == ("topological", "newton")


def test_models_newton_solves_with_amg_skip_the_pipeline_before_any_pass(monkeypatch):
    from ssprisk.operators import linalg

    ssp = RoverGrid(12, 12, seed=2).ssp
    monkeypatch.setattr(linalg, "AMG_MIN_UNKNOWNS", 100)
    monkeypatch.setattr(topo, "AMG_MIN_UNKNOWNS", 100)
    sol = solve(ssp, "E")
    assert sol.stats.methods == ("topological", "newton") and sol.stats.linear.backend == "amg"
    assert "row_arrays" not in vars(ssp)  # declined before the flat rows were built


def test_model_symmetry_is_computed_once_per_ssp(monkeypatch):
    from ssprisk.operators.linalg import edge_symmetry
    from ssprisk.solvers import evaluation

    ssp = RoverGrid(6, 6, seed=1).ssp
    pairs, succ, _ = ssp.positive_atoms(probabilities=False)
    direct = edge_symmetry(pairs // ssp.n_actions, succ, ssp.n_states)
    assert evaluation.model_symmetry(ssp) == direct > 0.9  # a grid: moves go both ways
    monkeypatch.setattr(evaluation, "edge_symmetry", lambda *a: 0.0)  # a second computation would give 0
    assert evaluation.model_symmetry(ssp) == direct
    assert evaluation.model_symmetry(random_ssp(20, 2, 3, seed=0)) == 0.0
