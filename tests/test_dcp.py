"""Tests of the difference-convex programs (dcp.py) against the exact solvers."""

import cvxpy as cp
import dccp
import numpy as np
import pytest

import ssprisk
from ssprisk import CVaR, EVaR, Expectation, IllPosedError, SolverError, solve
from ssprisk.dcp import build_dcp, solve_dcp
from ssprisk.dcp._program import RiskTransition
from ssprisk.model.examples import one_state_example, random_ssp


def rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.3), CVaR(0.7)], ids=lambda r: r.name)
@pytest.mark.parametrize("name", ["rover4x5", "random"])
def test_exact_dcp_matches_policy_iteration(name, risk, rover4x5):
    ssp = rover4x5.ssp if name == "rover4x5" else random_ssp(15, 3, 3, seed=2)
    ref = solve(ssp, risk)
    sol = solve_dcp(ssp, risk)
    assert sol.method == "dcp" and sol.status == "optimal" and sol.converged
    assert rel(sol.J, ref.J) < 1e-5
    np.testing.assert_array_equal(sol.policy, ref.policy) if name == "rover4x5" else None


def test_risk_neutral_lp_matches_to_1e7():
    ssp = random_ssp(30, 3, 4, seed=4)
    sol = solve_dcp(ssp, Expectation())
    assert sol.n_iter == 1 and rel(sol.J, solve(ssp, Expectation()).J) < 1e-7
    prog = build_dcp(ssp, Expectation())
    assert prog.is_convex and prog.problem.is_dcp()


@pytest.mark.parametrize("backend", ["atom", "partial_optimize"])
def test_exact_evar_on_small_instance(backend):
    ssp = random_ssp(5, 2, 3, seed=0)
    ref = solve(ssp, EVaR(0.7))
    sol = solve_dcp(ssp, EVaR(0.7), evar_backend=backend)
    assert sol.converged and rel(sol.J, ref.J) < 1e-5


def test_exact_evar_atom_on_rover(rover4x5):
    ssp = rover4x5.ssp
    assert rel(solve_dcp(ssp, EVaR(0.7)).J, solve(ssp, EVaR(0.7)).J) < 1e-5


def test_programs_are_dccp_and_vectorized(rover4x5):
    ssp = rover4x5.ssp
    for risk in (CVaR(0.3), EVaR(0.7)):
        for f in ("exact", "paper"):
            prog = build_dcp(ssp, risk, formulation=f)
            assert not prog.problem.is_dcp() and dccp.is_dccp(prog.problem)
            # one DC constraint block, not one per (s, a)
            assert len(prog.problem.constraints) <= 7


def test_risk_transition_atom_value_and_gradient():
    ssp = random_ssp(8, 2, 3, seed=1)
    s, a = np.nonzero(~ssp.is_goal[:, None] & np.ones((1, 2), bool))
    J = cp.Variable(8)
    rng = np.random.default_rng(0)
    J.value = rng.uniform(0, 10, 8)
    for risk in (CVaR(0.4), EVaR(0.4)):
        atom = RiskTransition(J, ssp.succ[s, a], ssp.prob[s, a], risk)
        assert atom.is_convex() and atom.is_incr(0)
        np.testing.assert_allclose(atom.value, risk.value(J.value[ssp.succ[s, a]], ssp.prob[s, a]))
        G = atom.grad[J].toarray()  # (S, n_pairs): column i is the worst-case q of pair i
        np.testing.assert_allclose(G.sum(axis=0), 1.0)
        np.testing.assert_allclose(G.T @ J.value, atom.value, rtol=1e-9)


@pytest.mark.parametrize("risk", [CVaR(0.7), CVaR(0.3), EVaR(0.7)], ids=lambda r: r.name)
def test_paper_formulation_is_a_relaxation(risk, rover4x5):
    """Documented behaviour: a value >= J* (an upper bound), typically at the artificial box."""
    ssp = rover4x5.ssp
    ref = solve(ssp, risk)
    try:
        sol = solve_dcp(ssp, risk, formulation="paper")
    except SolverError as exc:  # or it fails, and says so
        assert "status" in str(exc) or "linearize" in str(exc)
        return
    assert np.all(sol.J >= ref.J - 1e-6 * ref.J.max())
    assert sol.value_at() > ref.value_at() * 1.5  # far from J*: the shared zeta is a relaxation
    assert sol.info["at_bound"] and not sol.converged
    assert "upper bound" in sol.message


def test_paper_formulation_exact_for_expectation(rover4x5):
    ssp = rover4x5.ssp
    assert rel(solve_dcp(ssp, Expectation(), formulation="paper").J, solve(ssp, Expectation()).J) < 1e-7


def test_unbounded_first_subproblem_gives_clear_error(rover4x5):
    # A tiny tau_ini and no useful bound: the slack is cheap, dccp cannot converge in 2 steps.
    ssp = rover4x5.ssp
    with pytest.raises(SolverError, match="status"):
        solve_dcp(ssp, CVaR(0.3), tau_ini=0.005, max_iter=2, upper=1e6)


def test_ill_posed_dcp_raises():
    with pytest.raises(IllPosedError):
        solve_dcp(one_state_example(), CVaR(0.5))


def test_infeasible_bound_gives_clear_error():
    # An upper bound below J* (wrong on purpose): the LP is still feasible (J = 0 works), but the
    # optimum sits at the bound, which is reported rather than silently returned as J*.
    ssp = one_state_example()
    sol = solve_dcp(ssp, CVaR(0.7), upper=1.0)
    assert not sol.converged and sol.info["at_bound"] and sol.value_at() == pytest.approx(1.0)


def test_bad_arguments():
    ssp = one_state_example()
    with pytest.raises(ValueError, match="formulation"):
        build_dcp(ssp, CVaR(0.7), formulation="magic")
    with pytest.raises(ValueError, match="Expectation, CVaR and EVaR"):
        build_dcp(ssp, ssprisk.WorstCase())
    with pytest.raises(ValueError, match="init"):
        solve_dcp(ssp, CVaR(0.7), init="random")
    with pytest.raises(ValueError, match="upper"):
        build_dcp(ssp, CVaR(0.7), upper=-1)


def test_solve_dispatches_to_dcp():
    ssp = random_ssp(10, 2, 3, seed=0)
    a = solve(ssp, CVaR(0.3), method="dcp")
    assert a.method == "dcp" and rel(a.J, solve(ssp, CVaR(0.3)).J) < 1e-5


def test_warm_start_from_the_solution_converges_at_once(rover4x5):
    ssp = rover4x5.ssp
    ref = solve(ssp, CVaR(0.3))
    sol = solve_dcp(ssp, CVaR(0.3), init=ref.J)
    assert sol.converged and sol.n_iter <= 2 and rel(sol.J, ref.J) < 1e-6
    with pytest.raises(ValueError, match="init"):
        solve_dcp(ssp, CVaR(0.3), init=-np.ones(3))


def test_ill_posed_dcp_can_return():
    sol = solve_dcp(one_state_example(), CVaR(0.5), on_failure="return")
    assert not sol.converged and sol.status == "ill_posed" and sol.J[0] == np.inf
    assert solve(one_state_example(), CVaR(0.5), method="dcp", on_failure="return").J[0] == np.inf
