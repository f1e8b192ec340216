"""Tests of the solver settings (settings.py), the status vocabulary (status.py) and solve's options (api.py)."""

import numpy as np
import pytest

import ssprisk
from ssprisk import CVaR, solve, status
from ssprisk.model.examples import one_state_example, random_ssp
from ssprisk.solvers import NewtonSettings, PISettings, VISettings


def test_unknown_options_are_rejected_with_the_valid_ones():
    ssp = one_state_example()
    with pytest.raises(TypeError, match=r"unknown option\(s\) 'gauss_seidel'.*valid options: .*eval_max_iter"):
        solve(ssp, CVaR(0.7), method="pi", gauss_seidel=True)
    with pytest.raises(TypeError, match="tolerance"):
        ssprisk.newton(ssp, CVaR(0.7), tolerance=1e-3)
    with pytest.raises(ValueError, match="unknown method"):
        solve(ssp, CVaR(0.7), method="magic")


@pytest.mark.parametrize(
    ("options", "exc", "match"),
    [
        ({"tol": -1}, ValueError, "tol"),
        ({"tol": None}, TypeError, "tol"),
        ({"max_iter": 0}, ValueError, "max_iter"),
        ({"max_iter": 1.5}, TypeError, "max_iter"),
        ({"max_iter": None}, TypeError, "max_iter"),
        ({"max_iter": True}, TypeError, "max_iter"),
        ({"on_failure": "ignore"}, ValueError, "on_failure"),
        ({"linear_solver": "lu"}, ValueError, "linear_solver"),
        ({"n_sweeps": 0}, ValueError, "n_sweeps"),
        ({"check_wellposed": "yes"}, TypeError, "check_wellposed"),
        ({"certificate": 3}, TypeError, "certificate"),
    ],
)
def test_settings_are_validated_once(options, exc, match):
    with pytest.raises(exc, match=match):
        NewtonSettings(**options)
    with pytest.raises(exc, match=match):
        solve(one_state_example(), CVaR(0.7), **options)


def test_settings_objects_are_reusable_and_frozen():
    ssp = random_ssp(10, 2, 3, seed=0)
    s = PISettings(tol=1e-12)
    a = solve(ssp, CVaR(0.3), method="pi", settings=s)
    b = ssprisk.policy_iteration(ssp, CVaR(0.3), settings=s, max_iter=50)  # options override
    np.testing.assert_array_equal(a.J, b.J)
    with pytest.raises(AttributeError):
        s.tol = 1.0
    with pytest.raises(TypeError, match="settings must be a VISettings"):
        ssprisk.value_iteration(ssp, CVaR(0.3), settings=s)
    assert VISettings().tol == 1e-8 and PISettings().max_iter == 200 and NewtonSettings().max_iter == 100


def test_status_vocabulary_decides_convergence():
    assert status.is_converged(status.OPTIMAL)
    for s in (status.MAX_ITER, status.ILL_POSED, status.OPTIMAL_INACCURATE, status.OVERFLOW, status.UNBOUNDED):
        assert not status.is_converged(s)
    with pytest.raises(ValueError, match="unknown status"):
        status.is_converged("optimalish")
    assert status.from_cvxpy("optimal") == status.OPTIMAL and status.from_cvxpy("infeasible") is None


def test_converged_is_derived_from_the_status():
    ill = solve(one_state_example(), CVaR(0.5), on_failure="return")
    assert ill.status == status.ILL_POSED and not ill.converged and ill.ill_posed
    ok = solve(one_state_example(), CVaR(0.7))
    assert ok.status == status.OPTIMAL and ok.converged and not ok.ill_posed
    with pytest.raises(ssprisk.ConvergenceError, match="did not reach") as exc:
        ssprisk.value_iteration(one_state_example(), CVaR(0.7), max_iter=3)
    assert exc.value.status == status.MAX_ITER and not exc.value.solution.converged
    capped = ssprisk.value_iteration(one_state_example(), CVaR(0.7), max_iter=3, on_failure="return")
    assert capped.status == status.MAX_ITER and not capped.converged


def test_a_computed_certificate_is_reused():
    ssp = random_ssp(15, 2, 3, seed=2)
    cert = ssprisk.robust_certificate(ssp, CVaR(0.3))
    for method in ("newton", "pi", "vi"):
        sol = solve(ssp, CVaR(0.3), method=method, certificate=cert)
        assert sol.certificate is cert
        np.testing.assert_allclose(sol.J, solve(ssp, CVaR(0.3), method=method).J, rtol=1e-12)
    with pytest.raises(ValueError, match="certificate was computed for"):
        solve(ssp, CVaR(0.7), certificate=cert)


def test_warnings_point_at_the_callers_line():
    # a zero-cost 2-cycle next to cost-1 exits, solved as given (solve would collapse it): the
    # zero-cost-trap warning
    succ = np.array([[[1], [2]], [[0], [2]], [[2], [2]]])
    ssp = ssprisk.SSP(succ, np.ones((3, 2, 1)), [[0.0, 1.0], [0.0, 1.0], [0.0, 0.0]], goal=2, start=0)
    with pytest.warns(ssprisk.ConvergenceWarning, match="zero-cost actions") as rec:
        ssprisk.newton(ssp, CVaR(0.7), on_failure="return")
    assert rec[0].filename == __file__


def test_value_iteration_has_the_linear_solver_of_its_hand_over_and_certificate():
    with pytest.raises(ValueError, match="linear_solver"):
        VISettings(linear_solver="lu")
    ssp = random_ssp(10, 2, 3, seed=0)
    auto = ssprisk.value_iteration(ssp, "cvar:0.3")
    direct = ssprisk.value_iteration(ssp, "cvar:0.3", linear_solver="direct")
    assert direct.settings.linear_solver == "direct" and auto.settings.linear_solver == "auto"
    np.testing.assert_array_equal(direct.J, auto.J)  # below AMG_MIN_UNKNOWNS "auto" is the direct LU
