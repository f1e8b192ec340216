"""Tests of Assumption 1, Proposition 2 and the robust certificate (wellposed.py)."""

import numpy as np
import pytest

import ssprisk
from conftest import varied_widths
from ssprisk import (
    CVaR,
    EVaR,
    Expectation,
    MeanSemideviation,
    WorstCase,
    evaluate_policy,
    robust_certificate,
    solve,
    value_iteration,
)
from ssprisk.model.examples import chain_ssp, one_state_example, random_ssp
from ssprisk.operators.graph import attractor, graph_escape, robust_attractor
from ssprisk.wellposed import check_assumption1, proposition2_bound


# ----------------------------------------------------------------------------- the one-state example
def test_one_state_assumption_and_nominal_bound():
    ssp = one_state_example()
    chk = check_assumption1(ssp)
    assert chk.holds and chk.tau == 1 and chk.offending_states.size == 0
    b = proposition2_bound(ssp, tau=1)
    assert b.tau == 1 and b.p == pytest.approx(0.5) and b.bound == pytest.approx(2.0)


def test_one_state_nominal_bound_holds_for_E_tightly():
    ssp = one_state_example()
    assert solve(ssp, Expectation()).value_at() == pytest.approx(proposition2_bound(ssp).bound)


def test_paper_bound_violated_by_finite_cvar_value():
    """Documents the paper's error: Proposition 2's bound 2 < CVaR_0.7 value 3.5 < inf."""
    ssp = one_state_example()
    nominal = proposition2_bound(ssp).bound
    J = solve(ssp, CVaR(0.7)).value_at()
    assert np.isfinite(J) and J > nominal + 1.0


def test_one_state_robust_certificate():
    ssp = one_state_example()
    c = robust_certificate(ssp, CVaR(0.7))
    assert c.finite and c.all_policies_finite is None and c.tau == 1
    assert robust_certificate(ssp, CVaR(0.7), all_policies=True).all_policies_finite
    # the attractor's policy is the only one: its certified value is J* itself
    assert c.bound_method == "evaluation" and c.bound == pytest.approx(3.5, rel=1e-12) and c.bound >= 3.5
    assert np.isnan(c.u_bar) and c.all_policies_bound is None
    c = robust_certificate(ssp, CVaR(0.7), method="tau")
    assert c.bound_method == "tau" and c.bound == pytest.approx(3.5)  # tight as well
    assert c.u_bar == pytest.approx(0.5 / 0.7)
    for r in [CVaR(0.5), CVaR(0.2), EVaR(0.5), EVaR(0.3), WorstCase()]:
        c = robust_certificate(ssp, r, all_policies=True)
        assert not c.finite and not c.all_policies_finite and c.bound == np.inf
        assert c.offending_states.tolist() == [0] and c.traps.size == 0  # it reaches the goal: no trap
    c = robust_certificate(ssp, EVaR(0.51))
    assert c.finite and c.bound >= solve(ssp, EVaR(0.51)).value_at() - 1e-9


@pytest.mark.parametrize("p_loop", [0.2, 0.5, 0.8])
def test_cvar_and_evar_threshold_is_eps(p_loop):
    # The adversary can keep all the mass on the loop iff T(loop) >= eps.
    ssp = one_state_example(p_loop=p_loop)
    for cls in (CVaR, EVaR):
        assert not robust_certificate(ssp, cls(p_loop)).finite
        assert robust_certificate(ssp, cls(min(1.0, p_loop + 1e-6))).finite


# ----------------------------------------------------------------------------- Assumption 1 fails
def test_assumption1_fails_with_self_loop_and_reports_states():
    # state 0: action 0 to the goal, action 1 loops forever; state 1 always reaches state 0.
    succ = np.array([[[2], [0]], [[0], [0]], [[2], [2]]])
    ssp = ssprisk.SSP(succ, np.ones((3, 2, 1)), [1.0, 1.0, 0.0], goal=2, start=1)
    chk = check_assumption1(ssp)
    assert not chk.holds and chk.tau is None
    assert chk.offending_states.tolist() == [0, 1]
    assert proposition2_bound(ssp).bound == np.inf
    # yet a proper policy exists, so J* is finite: the certificate tells the two apart
    c = robust_certificate(ssp, Expectation(), all_policies=True)
    assert c.finite and not c.all_policies_finite and c.all_policies_bound == np.inf
    assert solve(ssp, CVaR(0.3)).value_at() == pytest.approx(2.0)


def test_layers_are_exact_on_a_chain():
    ssp = chain_ssp(5, 0.5)
    chk = check_assumption1(ssp)
    assert chk.tau == 5
    assert [layer.tolist() for layer in chk.layers] == [[5], [4], [3], [2], [1], [0]]


# ----------------------------------------------------------------------------- bounds hold
@pytest.mark.parametrize("seed", range(6))
def test_nominal_bound_holds_for_expectation(seed):
    ssp = random_ssp(30, 3, 4, seed=seed)
    b = proposition2_bound(ssp)
    assert b.tau_min is not None and b.bound < np.inf
    assert solve(ssp, Expectation()).J.max() <= b.bound + 1e-9
    # and for every policy, not only the optimal one
    rng = np.random.default_rng(seed)
    for _ in range(5):
        pol = rng.integers(0, 3, 30)
        assert evaluate_policy(ssp, Expectation(), pol).J.max() <= b.bound + 1e-9
    # minimizing over tau never makes it worse than tau_min
    assert b.bound <= proposition2_bound(ssp, tau=b.tau_min).bound + 1e-12


@pytest.mark.parametrize(
    "risk", [CVaR(0.3), CVaR(0.7), EVaR(0.3), EVaR(0.7), MeanSemideviation(1.0)], ids=lambda r: r.name
)
@pytest.mark.parametrize("seed", range(4))
def test_robust_bound_holds(risk, seed):
    ssp = random_ssp(30, 3, 4, seed=seed)
    c = robust_certificate(ssp, risk, all_policies=True)
    assert c.finite
    J = solve(ssp, risk).J
    assert J.max() <= c.bound * (1 + 1e-9)
    if c.all_policies_finite:
        rng = np.random.default_rng(seed)
        for _ in range(5):
            pol = rng.integers(0, 3, 30)
            assert evaluate_policy(ssp, risk, pol).J.max() <= c.all_policies_bound * (1 + 1e-9)


def test_robust_bound_reduces_to_nominal_for_expectation():
    ssp = random_ssp(20, 2, 3, seed=4)
    c = robust_certificate(ssp, Expectation(), all_policies=True)
    b = proposition2_bound(ssp)
    assert c.all_policies_bound == pytest.approx(b.bound)


# ----------------------------------------------------------------------------- verdict vs solvers
@pytest.mark.parametrize("seed", range(12))
def test_certificate_verdict_agrees_with_solvers(seed):
    # weak progress: some of these are finite, some are not
    ssp = random_ssp(12, 2, 3, seed=seed, progress=(0.3, 0.9))
    for risk in (CVaR(0.4), EVaR(0.5), Expectation()):
        c = robust_certificate(ssp, risk)
        if c.finite:
            sol = solve(ssp, risk)
            assert sol.converged and np.all(np.isfinite(sol.J)) and sol.J.max() <= c.bound * (1 + 1e-9)
        else:
            with pytest.raises(ssprisk.IllPosedError):
                solve(ssp, risk)
            # value iteration without the check grows without bound on the offending states:
            # the trap argument gives min_C J_k >= k * min cost.
            k = 400
            J = np.zeros(ssp.n_states)
            for _ in range(k):
                J, _ = ssprisk.operators.bellman_operator(ssp, risk, J)
            off = c.offending_states
            assert J[off].min() >= k * ssp.cost[~ssp.is_goal].min() * (1 - 1e-9)
            with pytest.raises(ssprisk.ConvergenceError, match="did not reach"):
                value_iteration(ssp, risk, check_wellposed=False, max_iter=k)
            vi = value_iteration(ssp, risk, check_wellposed=False, max_iter=k, on_failure="return")
            assert not vi.converged and vi.status == "max_iter"


def test_certificate_verdicts_mixed_in_sample():
    verdicts = {
        robust_certificate(random_ssp(12, 2, 3, seed=s, progress=(0.3, 0.9)), CVaR(0.4)).finite for s in range(12)
    }
    assert verdicts == {True, False}  # the test above exercised both branches


def test_worst_case_needs_every_successor():
    # WorstCase: a pair progresses only if all its successors are in the attractor.
    ssp = chain_ssp(3, 0.9)
    assert not robust_certificate(ssp, WorstCase()).finite
    assert robust_certificate(chain_ssp(3, 1.0), WorstCase()).finite


def test_bound_is_inf_when_not_finite_and_tau_none():
    c = robust_certificate(one_state_example(), CVaR(0.5))
    assert c.tau is None and c.bound == np.inf and not c.finite_states[0] and c.finite_states[1]


def test_bad_tau_arguments():
    ssp = chain_ssp(5, 0.5)
    with pytest.raises(ValueError, match="below Assumption 1"):
        proposition2_bound(ssp, tau=2)
    with pytest.raises(ValueError, match="below Assumption 1"):
        proposition2_bound(ssp, tau_max=2)


@pytest.mark.parametrize("size", [(4, 5), (10, 10)])
def test_bounds_hold_on_rover_grids(size):
    from ssprisk.paper.reproduction import PAPER_RISKS
    from ssprisk.rover.grid import paper_grid

    t = ssprisk.paper.bound_table({"g": paper_grid(*size).ssp}, PAPER_RISKS)
    assert t.finite.all() and t.robust_holds.all()
    assert t.loc[t.risk == "E", "prop2_holds"].item()


def _scan_bound(ssp, risk, tau, policy=None):
    """min over k in [tau, 2 tau + 10] of k c_bar / (1 - max_s u_k(s)), by the plain recursion."""
    from ssprisk.operators.bellman import risk_values

    u, best = (~ssp.is_goal).astype(float), np.inf
    for k in range(1, 2 * tau + 11):
        if policy is None:
            r = np.where(ssp.available, risk_values(ssp, risk, u, outcome_costs=False), -np.inf).max(axis=1)
        else:
            r = risk_values(ssp, risk, u, policy=policy, outcome_costs=False)
        u = np.where(ssp.is_goal, 0.0, r)
        if k >= max(tau, 1) and u.max() < 1:
            best = min(best, k * ssp.max_cost / (1 - u.max()))
    return best


@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.7), EVaR(0.7)], ids=lambda r: r.name)
@pytest.mark.parametrize("seed", range(3))
def test_early_stop_of_the_bound_scan_gives_the_full_scans_bound(risk, seed):
    """The scan stops once k c_bar exceeds the best bound: no later k can do better."""
    ssp = random_ssp(25, 3, 4, seed=seed)
    c = robust_certificate(ssp, risk, method="tau", all_policies=True)
    assert c.finite
    by_policy = _scan_bound(ssp, risk, c.tau, policy=np.where(c.policy >= 0, c.policy, 0))
    expected = min(by_policy, _scan_bound(ssp, risk, c.tau)) if c.all_policies_finite else by_policy
    assert c.bound == pytest.approx(expected, rel=1e-12)


def _padded_with_missing_actions(seed: int) -> ssprisk.SSP:
    """:func:`conftest.varied_widths` (the certificate buckets atoms by width) where every third
    state misses an action (the all-policies scan skips pairs)."""
    available = np.ones((25, 3), bool)
    available[::3, 1] = False
    return varied_widths(seed, available)


@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.7), EVaR(0.7)], ids=lambda r: r.name)
@pytest.mark.parametrize("seed", range(3))
def test_the_bound_scan_over_width_buckets_and_missing_actions_is_the_full_scan(risk, seed):
    ssp = _padded_with_missing_actions(seed)
    assert ssp.atom_buckets is not None and not ssp.available.all()
    c = robust_certificate(ssp, risk, method="tau", all_policies=True)
    assert c.finite
    by_policy = _scan_bound(ssp, risk, c.tau, policy=np.where(c.policy >= 0, c.policy, 0))
    expected = min(by_policy, _scan_bound(ssp, risk, c.tau)) if c.all_policies_finite else by_policy
    assert c.bound == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_the_bfs_attractor_of_the_expectation_is_the_layered_one(seed):
    """reach_attractor (one BFS) against the general per-layer attractor with plain reachability:
    the same layers, the same policy (least mass outside, then the lowest action)."""
    rng = np.random.default_rng(seed)
    for ssp in (random_ssp(30, 3, 4, seed=seed), varied_widths(seed)):
        for allowed in (None, rng.random((ssp.n_states, ssp.n_actions)) < 0.6):
            general = attractor(ssp, graph_escape(ssp), mode="some", allowed=allowed)
            fast = robust_attractor(ssp, Expectation(), allowed=allowed)
            assert len(fast.layers) == len(general.layers)
            for a, b in zip(fast.layers, general.layers, strict=True):
                np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(fast.layer_of, general.layer_of)
            np.testing.assert_array_equal(fast.policy, general.policy)


# ----------------------------------------------------------------------------- the evaluation bound
@pytest.mark.parametrize(
    "risk", [Expectation(), CVaR(0.3), CVaR(0.7), EVaR(0.3), EVaR(0.7), MeanSemideviation(1.0)], ids=lambda r: r.name
)
@pytest.mark.parametrize("seed", range(4))
def test_the_evaluation_bound_lies_between_the_policys_value_and_its_tau_bound(risk, seed):
    """J* <= J_mu <= bound <= J_mu (1 + BOUND_TOL), with J_mu evaluated independently to 1e-10;
    the tau-step bound along the same policy bounds J_mu too, so it is never much tighter."""
    from ssprisk.solvers.bounds import BOUND_TOL

    ssp = random_ssp(30, 3, 4, seed=seed)
    c = robust_certificate(ssp, risk)
    assert c.finite and c.bound_method == "evaluation"
    pol = np.where(c.policy >= 0, c.policy, 0)
    J_mu = evaluate_policy(ssp, risk, pol, tol=1e-10).J.max()
    assert solve(ssp, risk).J.max() <= J_mu * (1 + 1e-9)
    assert J_mu * (1 - 1e-9) <= c.bound <= J_mu * (1 + BOUND_TOL) * (1 + 1e-9)
    tau = robust_certificate(ssp, risk, method="tau")
    assert tau.bound_method == "tau" and J_mu <= tau.bound * (1 + 1e-9)
    assert c.bound <= tau.bound * (1 + BOUND_TOL) * (1 + 1e-9)


def test_the_evaluation_bound_certifies_a_free_loop():
    """A zero-cost self-loop on the policy's path: the free-run form of the a-posteriori bound
    still certifies the policy's value."""
    # state 0: cost 0, stays w.p. 0.5, else moves to state 1; state 1: cost 1 to the goal (2)
    P = np.zeros((1, 3, 3))  # P[a, s, s']
    P[0, 0, :2] = 0.5
    P[0, 1, 2] = P[0, 2, 2] = 1.0
    ssp = ssprisk.SSP.from_dense(P, [[0.0], [1.0], [0.0]], goal=2, start=0)
    for risk in (Expectation(), CVaR(0.7)):
        c = robust_certificate(ssp, risk)
        assert c.finite and c.bound_method == "evaluation"
        assert 1.0 <= c.bound <= 1.0 + 1e-3  # J = 1 at both states, whatever the loop does


@pytest.mark.parametrize("delta", [1e-6, 1e-14])
def test_near_the_limit_of_double_precision_the_smaller_bound_is_taken(delta):
    """CVaR_eps with eps just above the self-loop's 0.5: J* = 1 / (1 - 0.5 / eps), up to 1e14.
    The evaluation is certified beyond float64's round-off (residuals in difference form and
    double-double), so even at 1e14 it is tight and no larger than the tau-step bound (tight
    on this example too)."""
    ssp, risk = one_state_example(), CVaR(0.5 * (1 + delta))
    exact = risk.eps / (risk.eps - 0.5)  # eps - 0.5 is exact in floating point (Sterbenz)
    c = robust_certificate(ssp, risk)
    tau = robust_certificate(ssp, risk, method="tau").bound
    assert exact * (1 - 1e-9) <= c.bound <= exact * (1 + 1e-9)
    assert c.bound_method == "evaluation" and c.bound <= tau * (1 + 1e-9)


def test_without_an_evaluation_the_tau_bound_is_used(monkeypatch):
    ssp = random_ssp(12, 2, 3, seed=2)
    tau = robust_certificate(ssp, CVaR(0.7), method="tau")
    monkeypatch.setattr(ssprisk.solvers.bounds, "policy_value_bound", lambda *a, **k: (np.inf, np.inf))
    c = robust_certificate(ssp, CVaR(0.7))
    assert c.bound_method == "tau" and c.bound == tau.bound and c.u_bar == tau.u_bar


def test_policy_value_bound_of_an_improper_policy_is_infinite():
    from ssprisk.solvers.bounds import policy_value_bound

    # action 1 of state 0 loops forever at cost 1
    succ = np.array([[[2], [0]], [[2], [2]], [[2], [2]]])
    ssp = ssprisk.SSP(succ, np.ones((3, 2, 1)), [1.0, 1.0, 0.0], goal=2, start=0)
    assert policy_value_bound(ssp, Expectation(), [0, 0, 0])[0] == pytest.approx(1.0)
    assert policy_value_bound(ssp, Expectation(), [1, 0, 0]) == (np.inf, np.inf)


def test_certificate_options():
    ssp = random_ssp(12, 2, 3, seed=1)
    full = robust_certificate(ssp, CVaR(0.7), all_policies=True)
    assert full.bound == min(robust_certificate(ssp, CVaR(0.7)).bound, full.all_policies_bound)
    bare, decided = (
        robust_certificate(ssp, CVaR(0.7), bound=False),
        ssprisk.wellposed.finite_certificate(ssp, CVaR(0.7)),
    )
    assert bare.bound == np.inf and bare.all_policies_finite is None and bare.bound_method == "none"
    assert np.array_equal(bare.policy, decided.policy) and np.array_equal(bare.policy, full.policy)
    assert bare.tau == full.tau and np.isnan(bare.u_bar)
    with pytest.raises(ValueError, match="method must be one of"):
        robust_certificate(ssp, CVaR(0.7), method="scan")
