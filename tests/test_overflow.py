"""Values near and beyond float64's largest: a status, never NaN, in every method and measure.

The model is the one-state example with a huge cost c (self-loop 1/2, goal 1/2), whose values
are c / (1 - rho(1_stay)) by positive homogeneity: 2c (E), c / (1 - 0.5/0.7) (CVaR_0.7),
4c (mean-semideviation, kappa 1), c / (1 - EVaR_0.7(Bernoulli(1/2))) and +inf (worst case).
"""

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import ssprisk
from ssprisk import CVaR, EVaR, Expectation, MeanSemideviation, WorstCase


def _evar_bernoulli(eps: float) -> float:
    # EVaR_eps of the indicator of an event of probability 1/2, by its own scalar search
    f = lambda z: (math.log(0.5 * math.exp(z) + 0.5) + math.log(1 / eps)) / z  # noqa: E731
    return minimize_scalar(f, bounds=(1e-6, 60.0), method="bounded", options={"xatol": 1e-12}).fun


FACTOR = {  # J / c
    "E": 2.0,
    "CVaR_0.7": 1 / (1 - 0.5 / 0.7),
    "MSD": 4.0,
    "EVaR_0.7": 1 / (1 - _evar_bernoulli(0.7)),
    "worst": math.inf,
}
MEASURES = {"E": Expectation(), "CVaR_0.7": CVaR(0.7), "MSD": MeanSemideviation(1.0), "EVaR_0.7": EVaR(0.7),
            "worst": WorstCase()}  # fmt: skip
TOL = {"dcp": 1e-4, "vi": 1e-6}


def _model(cost: float) -> ssprisk.SSP:
    return ssprisk.SSP.from_dense(np.array([[[0.5, 0.5], [0.0, 1.0]]]), [[cost], [0.0]], goal=1, start=0)


@pytest.mark.parametrize("cost", [1e300, 5e307])
@pytest.mark.parametrize("measure", list(MEASURES))
@pytest.mark.parametrize("method", ["newton", "pi", "vi", "dcp", "evaluate"])
def test_huge_costs_give_the_value_or_the_overflow_status_never_nan(cost, measure, method):
    risk = MEASURES[measure]
    if method == "dcp" and measure in ("MSD", "worst"):
        pytest.skip("the DCPs are built for E, CVaR and EVaR")
    with np.errstate(over="ignore"):
        exact = cost * FACTOR[measure]
    if method == "evaluate":
        sol = ssprisk.evaluate_policy(_model(cost), risk, [0, 0], on_failure="return")
    else:
        sol = ssprisk.solve(_model(cost), risk, method=method, on_failure="return")
    assert not np.isnan(sol.J).any() and sol.J[1] == 0.0
    if math.isinf(FACTOR[measure]):
        assert sol.status == "ill_posed" and sol.J[0] == np.inf  # no robustly proper policy
    elif math.isinf(exact):
        assert sol.status == "overflow" and sol.J[0] == np.inf, sol.message
        assert "overflow" in sol.message or "double precision" in sol.message
    else:
        assert sol.status == "optimal", sol.message
        assert sol.J[0] == pytest.approx(exact, rel=TOL.get(method, 1e-9))
