"""Double-double arithmetic (risk/compensated.py) and the residuals in difference form beyond float64
(operators.bellman.residuals, RiskMeasure.precise_kernel): exact against rational arithmetic."""

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import ssprisk
from ssprisk import CVaR, EVaR, Expectation, MeanSemideviation, WorstCase
from ssprisk.operators.bellman import q_values, residuals
from ssprisk.risk.compensated import dd_add, dd_div, dd_dot, two_prod, two_sum

finite = st.floats(min_value=-1e200, max_value=1e200, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(finite, finite)
def test_two_sum_and_two_prod_are_error_free(a, b):
    s, e = two_sum(np.array(a), np.array(b))
    assert Fraction(float(s)) + Fraction(float(e)) == Fraction(a) + Fraction(b)
    if all(x == 0 or 1e-100 < abs(x) < 1e140 for x in (a, b)):  # products and their errors within range
        p, f = two_prod(np.array(a), np.array(b))
        assert Fraction(float(p)) + Fraction(float(f)) == Fraction(a) * Fraction(b)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-6, 1.0), st.floats(-1e13, 1e13)), min_size=1, max_size=6))
def test_a_double_double_dot_product_is_exact_to_eps_squared(terms):
    p = np.array([t[0] for t in terms])[:, None]
    d = np.array([t[1] for t in terms])[:, None]
    hi, lo = dd_dot(p, (d, np.zeros_like(d)))
    exact = sum(Fraction(float(pk)) * Fraction(float(dk)) for pk, dk in zip(p[:, 0], d[:, 0], strict=True))
    size = sum(abs(Fraction(float(pk)) * Fraction(float(dk))) for pk, dk in zip(p[:, 0], d[:, 0], strict=True))
    err = abs(Fraction(float(hi[0])) + Fraction(float(lo[0])) - exact)
    assert err <= 16 * len(terms) * Fraction(np.finfo(float).eps) ** 2 * size + Fraction(1e-300)  # or underflow


def test_dd_div_and_add_round_trip():
    x = two_sum(np.array([1e16]), np.array([1.0]))  # 1e16 + 1, beyond float64
    y = dd_div(x, 0.7)
    back = dd_add((y[0] * 0.7, np.zeros(1)), (two_prod(y[0], np.array([0.7]))[1] + y[1] * 0.7, np.zeros(1)))
    assert abs((back[0][0] - 1e16) + back[1][0] - 1.0) < 1e-3


def _exact_cvar(v, p, eps):
    eps, before, total = Fraction(eps), Fraction(0), Fraction(0)
    for vk, pk in sorted(zip(v, p, strict=True), key=lambda t: -t[0]):
        w = max(min(Fraction(pk), eps - before), Fraction(0))
        total += w * Fraction(vk)
        before += Fraction(pk)
    return total / eps


@pytest.mark.parametrize("seed", range(20))
def test_precise_kernels_match_rational_arithmetic_within_their_error_bound(seed):
    rng = np.random.default_rng(seed)
    K = int(rng.integers(1, 6))
    p = rng.dirichlet(np.ones(K))
    p[-1] = 1.0 - p[:-1].sum()
    big = rng.uniform(1e12, 1e13)
    v = np.round(big * rng.choice([0.0, 1.0], K) + rng.normal(0, 10, K), 3)  # huge and small atoms, as at a goal
    dT = (v[:, None], np.zeros((K, 1)))
    for risk, exact in [
        (Expectation(), sum(Fraction(float(a)) * Fraction(float(b)) for a, b in zip(v, p, strict=True))),
        (CVaR(0.3), _exact_cvar(v, p, 0.3)),
        (CVaR(0.7), _exact_cvar(v, p, 0.7)),
        (WorstCase(), Fraction(float(v[p > 0].max()))),
    ]:
        (hi, lo), err = risk.precise_kernel(dT, p[:, None])
        got = Fraction(float(hi[0])) + Fraction(float(lo[0]))
        assert abs(got - exact) <= Fraction(float(err[0])) + Fraction(1, 10**30), risk.name
        assert float(err[0]) <= 1e-12 * max(1.0, float(np.abs(v).max())) * 1e-3  # eps^2, not eps
    # mean-semideviation and EVaR: the double-double value agrees with the float64 kernel to its round-off
    for risk in (MeanSemideviation(0.5), EVaR(0.5)):
        (hi, lo), err = risk.precise_kernel(dT, p[:, None])
        plain = risk.value_kernel(v[:, None], p[:, None])[0][0]
        assert abs(hi[0] + lo[0] - plain) <= 8 * K * np.finfo(float).eps * np.abs(v).max() + float(err[0])


@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.7), EVaR(0.7), MeanSemideviation(0.5), WorstCase()],
                         ids=lambda r: r.name)  # fmt: skip
def test_residuals_in_difference_form_equal_the_direct_ones_on_ordinary_values(risk):
    ssp = ssprisk.model.examples.random_ssp(30, 3, 4, seed=3)
    J = ssprisk.solve(ssp, risk, on_failure="return").J
    J = np.where(np.isfinite(J), J, 0.0) + np.random.default_rng(0).uniform(0, 1, ssp.n_states) * ~ssp.is_goal
    R, err = residuals(ssp, risk, J)
    direct = q_values(ssp, risk, J) - J[:, None]
    ok = ssp.available & ~ssp.is_goal[:, None]
    scale = 8 * ssp.n_successors * np.finfo(float).eps * max(1.0, float(np.abs(J).max()))
    assert np.all(np.abs(R - direct)[ok] <= scale + err[ok])
    Rmu, _ = residuals(ssp, risk, J, policy=np.zeros(ssp.n_states, int))
    np.testing.assert_allclose(Rmu, R[:, 0], rtol=0, atol=1e-13)
