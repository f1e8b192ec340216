"""Tests of the one-step coherent risk measures (risk.py)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linprog, minimize_scalar

from conftest import ALL_MEASURES
from ssprisk import (
    CVaR,
    EVaR,
    Expectation,
    MeanSemideviation,
    RiskMeasure,
    WorstCase,
    parse_risk,
    robust_certificate,
    solve,
)
from ssprisk.risk import coherence_check

ALL = ALL_MEASURES
IDS = [repr(r) for r in ALL]


def random_dists(rng, n, K, zero_frac=0.2):
    p = rng.dirichlet(np.ones(K), size=n)
    p = np.where(rng.random((n, K)) < zero_frac, 0.0, p)
    p[:, 0] += 1e-3  # never an all-zero row
    p /= p.sum(axis=1, keepdims=True)
    v = rng.normal(size=(n, K)) * rng.uniform(0.1, 10, size=(n, 1))
    # ties
    v[: n // 4, 1] = v[: n // 4, 0]
    return v, p


# ----------------------------------------------------------------------------- closed forms
def test_cvar_closed_forms():
    # two-point: X = 10 w.p. 0.2, 0 w.p. 0.8
    v, p = [0.0, 10.0], [0.8, 0.2]
    assert CVaR(0.2).value(v, p) == pytest.approx(10.0)
    assert CVaR(0.4).value(v, p) == pytest.approx(5.0)  # half the tail is the 10
    assert CVaR(1.0).value(v, p) == pytest.approx(2.0)
    assert CVaR(0.1).value(v, p) == pytest.approx(10.0)
    # three-point
    v, p = [1.0, 2.0, 3.0], [0.5, 0.3, 0.2]
    assert CVaR(0.5).value(v, p) == pytest.approx((0.2 * 3 + 0.3 * 2) / 0.5)
    assert CVaR(0.3).value(v, p) == pytest.approx((0.2 * 3 + 0.1 * 2) / 0.3)


def test_evar_closed_form_bernoulli():
    # Bernoulli(r): EVaR_eps = inf_z log((1 - r + r e^z)/eps)/z; compare with a fine 1-D search.
    r, eps = 0.3, 0.6
    z = np.exp(np.linspace(-8, 6, 200001))
    brute = np.min(np.log((1 - r + r * np.exp(z)) / eps) / z)
    assert EVaR(eps).value([0.0, 1.0], [1 - r, r]) == pytest.approx(brute, rel=1e-8)
    # eps <= P(X = max) gives the max, the infimum not attained
    assert EVaR(0.3).value([0.0, 1.0], [0.7, 0.3]) == 1.0
    assert EVaR(0.2).value([0.0, 1.0], [0.7, 0.3]) == 1.0


def test_two_state_orderings_known():
    v, p = [0.0, 1.0], [0.5, 0.5]
    assert Expectation().value(v, p) == 0.5
    assert WorstCase().value(v, p) == 1.0
    assert MeanSemideviation(1.0).value(v, p) == pytest.approx(0.5 + 0.25)


# ----------------------------------------------------------------------------- limits
@pytest.mark.parametrize("cls", [CVaR, EVaR])
def test_eps_one_is_mean(cls):
    rng = np.random.default_rng(0)
    v, p = random_dists(rng, 200, 5)
    np.testing.assert_allclose(cls(1.0).value(v, p), (v * p).sum(1), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cls", [CVaR, EVaR])
def test_eps_to_zero_is_max(cls):
    rng = np.random.default_rng(1)
    v, p = random_dists(rng, 200, 5)
    vmax = WorstCase().value(v, p)
    # CVaR reaches the max once eps <= P(max); EVaR also once eps <= P(X = max)
    np.testing.assert_allclose(cls(1e-6).value(v, p), vmax, rtol=1e-12, atol=1e-12)
    # and the convergence is monotone in eps
    prev = cls(1.0).value(v, p)
    for e in [0.8, 0.5, 0.2, 0.05, 0.01]:
        cur = cls(e).value(v, p)
        assert np.all(cur >= prev - 1e-10)
        prev = cur


def test_evar_approaches_max_continuously():
    v, p = [0.0, 1.0, 2.0], [0.6, 0.3, 0.1]
    vals = [EVaR(e).value(v, p) for e in [0.5, 0.2, 0.12, 0.1]]
    assert np.all(np.diff(vals) > 0) and vals[-1] == 2.0 and vals[-2] < 2.0


# ----------------------------------------------------------------------------- ordering
def test_ordering_E_cvar_evar_max():
    rng = np.random.default_rng(2)
    v, p = random_dists(rng, 2000, 6)
    for eps in [0.05, 0.3, 0.7, 0.95]:
        e = Expectation().value(v, p)
        c = CVaR(eps).value(v, p)
        ev = EVaR(eps).value(v, p)
        m = WorstCase().value(v, p)
        assert np.all(e <= c + 1e-10) and np.all(c <= ev + 1e-9) and np.all(ev <= m + 1e-10)


# ----------------------------------------------------------------------------- independent checks
def cvar_lp(v, p, eps):
    # max q.v  s.t. 0 <= q <= p/eps, sum q = 1
    res = linprog(-v, A_eq=np.ones((1, len(v))), b_eq=[1.0], bounds=[(0, pi / eps) for pi in p], method="highs")
    assert res.status == 0
    return -res.fun


def evar_1d(v, p, eps):
    vmax = v[p > 0].max()
    if eps <= p[v == vmax].sum():
        return vmax

    def f(lz):
        with np.errstate(over="ignore", invalid="ignore"):  # the far ends of the bracket over/underflow
            return (np.log(np.sum(p * np.exp(np.exp(lz) * (v - vmax)))) - np.log(eps)) / np.exp(lz) + vmax

    best = min(
        minimize_scalar(f, bounds=(a, a + 4), method="bounded", options={"xatol": 1e-12}).fun
        for a in np.arange(-14, 14, 2.0)
    )
    return min(best, vmax)


def test_cvar_matches_lp():
    rng = np.random.default_rng(3)
    v, p = random_dists(rng, 300, 5)
    for eps in [0.1, 0.3, 0.7]:
        ours = CVaR(eps).value(v, p)
        ref = np.array([cvar_lp(v[i], p[i], eps) for i in range(len(v))])
        np.testing.assert_allclose(ours, ref, atol=1e-9, rtol=0)


def test_evar_matches_minimize_scalar():
    rng = np.random.default_rng(4)
    v, p = random_dists(rng, 150, 5)
    for eps in [0.1, 0.3, 0.7, 0.95]:
        ours = EVaR(eps).value(v, p)
        ref = np.array([evar_1d(v[i], p[i], eps) for i in range(len(v))])
        # the 1-D search can only be above the infimum
        assert np.all(ours <= ref + 1e-9 * np.abs(ref))
        np.testing.assert_allclose(ours, ref, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("eps", [0.05, 0.3, 0.7, 0.95])
@pytest.mark.parametrize("family", ["normal", "sparse"])
def test_evar_matches_a_vectorized_golden_section_on_many_distributions(eps, family):
    """EVaR's batched root against an independent minimization of the objective
    (1/z) log(E e^{zX} / eps) over log z, by golden section (no derivatives, no root), on
    20,000 random distributions at a time: a scan for rare failures of the Newton iteration
    (a 2-cycle gave a value 29% too high on one of 10^6: see the two-cycle test below)."""
    rng = np.random.default_rng(7 if family == "normal" else 8)
    n = 20_000
    if family == "normal":
        v, p = rng.standard_normal((n, 5)) * 10, rng.dirichlet(np.ones(5), size=n)
    else:  # wide values, some atoms nearly null
        v, p = rng.random((n, 5)) * 1e3, rng.dirichlet(np.full(5, 0.3), size=n)
    vmax = v.max(axis=1)
    r = vmax - v.min(axis=1)
    y = (v - vmax[:, None]) / r[:, None]

    def objective(lz):  # in the scaled units y, whose maximum is 0
        z = np.exp(lz)
        with np.errstate(divide="ignore", under="ignore"):
            return (np.log((p * np.exp(z[:, None] * y)).sum(axis=1)) - np.log(eps)) / z

    a, b, g = np.full(n, -20.0), np.full(n, 20.0), (math.sqrt(5) - 1) / 2
    for _ in range(80):  # 40 * 0.618^80 < 1e-15 in log z
        c1, c2 = b - g * (b - a), a + g * (b - a)
        left = objective(c1) < objective(c2)
        a, b = np.where(left, a, c1), np.where(left, c2, b)
    ref = vmax + r * np.minimum(objective(0.5 * (a + b)), 0.0)
    ref = np.where(eps <= np.where(v == vmax[:, None], p, 0.0).sum(axis=1), vmax, ref)  # not attained
    np.testing.assert_allclose(EVaR(eps).value(v, p), ref, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("eps", [0.3, 0.5, 0.7, 0.95])
def test_evar_root_is_a_newton_fixed_point(eps):
    """The root z* that EVaR's worst-case hook returns solves KL(q_z || p) = ln(1/eps) to
    round-off: one more Newton step on log z, computed here independently in float64, moves
    it by at most 1e-11 (so stopping once a step is below rtol loses nothing), cold and warm
    started."""
    rng = np.random.default_rng(int(eps * 100))
    v0 = rng.random((20000, 5))
    p0 = rng.dirichlet(np.ones(5), size=20000) * 0.995 + 0.001  # no near-null atoms
    for warm in (None, "warm"):
        v, p = v0, p0
        hint = None if warm is None else EVaR(eps).worst_case_kernel(v * 0.97, p)[2]
        _, q, z = EVaR(eps).worst_case_kernel(v, p, hint)
        inner = np.isfinite(z)  # NaN: the maximal atom carries at least eps (value = max)
        assert inner.sum() >= 2000
        v, p, q, z = v[inner], p[inner], q[inner], z[inner]
        y = v - v.max(axis=1, keepdims=True)
        w = p * np.exp(z[:, None] * y)
        Z = w.sum(axis=1)
        m = (w * y).sum(axis=1) / Z
        var = (w * y * y).sum(axis=1) / Z - m * m
        g = z * m - np.log(Z) - np.log(1 / eps)  # KL(q_z || p) - ln(1/eps)
        assert np.abs(g / (z * z * var)).max() <= 1e-11
        np.testing.assert_allclose(q, w / Z[:, None], rtol=1e-12, atol=0)


def test_evar_root_caught_in_a_newton_two_cycle():
    """KL(q_z || p) is convex-concave in log z, and on this distribution (one of 10^6 random
    ones) Newton's iteration on log z cycles between two points: it used to for all 200
    steps, and EVaR_0.3 came out 9.95, above the largest value 7.90. Checked against the 1-D
    minimization of the objective, the maximum, and monotonicity in eps."""
    v = np.array([3.2711741597980466, -6.138727925181965, 4.701611930365564, 7.8963943492797455, -17.481006769636146])
    p = np.array(
        [0.14710057199720228, 0.13604332277281977, 0.23526838311358847, 0.23631853070058173, 0.24526919141580789]
    )
    p = p / p.sum()
    eps = [0.2, 0.25, 0.3, 0.35, 0.5, 0.7]
    ours = np.array([EVaR(e).value(v, p) for e in eps])
    ref = np.array([evar_1d(v, p, e) for e in eps])
    np.testing.assert_allclose(ours, ref, rtol=1e-9)
    assert np.all(ours <= v.max()) and np.all(np.diff(ours) <= 0)


@pytest.mark.parametrize("eps", [0.3, 0.7])
def test_evar_roots_left_by_max_iter_are_finished_by_bisection(eps):
    """With max_iter=2 almost every root is left to the bisection after the Newton steps:
    the values, worst-case kernels and roots agree with the default iteration's."""
    rng = np.random.default_rng(11)
    v, p = random_dists(rng, 3000, 5)
    val, q, z = EVaR(eps).worst_case_kernel(v, p)
    val2, q2, z2 = EVaR(eps, max_iter=2).worst_case_kernel(v, p)
    np.testing.assert_allclose(val2, val, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(q2, q, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(z2, z, rtol=1e-11, equal_nan=True)


def test_evar_large_values_do_not_overflow():
    v = np.array([0.0, 5e5, 1e6])
    p = np.array([0.5, 0.3, 0.2])
    val = EVaR(0.3).value(v, p)
    assert np.isfinite(val)
    # scale equivariance (positive homogeneity) against the unit-scale problem
    assert val == pytest.approx(1e6 * EVaR(0.3).value(v / 1e6, p), rel=1e-10)
    assert EVaR(0.3).value(v + 1e7, p) == pytest.approx(val + 1e7, rel=1e-12)


# ----------------------------------------------------------------------------- dual representation
@pytest.mark.parametrize("risk", ALL, ids=IDS)
def test_worst_case_in_envelope_and_attains_value(risk):
    rng = np.random.default_rng(5)
    v, p = random_dists(rng, 500, 5)
    val, q = risk.value_and_worst_case(v, p)
    np.testing.assert_allclose(val, risk.value(v, p), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(q, risk.worst_case(v, p), rtol=1e-13, atol=1e-13)
    assert np.all(q >= -1e-15)
    np.testing.assert_allclose(q.sum(-1), 1.0, atol=1e-12)
    assert np.all(q[p == 0] == 0)
    assert risk.in_envelope(q, p).all()
    np.testing.assert_allclose((q * v).sum(-1), val, rtol=1e-9, atol=1e-9)


def test_envelope_specific_bounds():
    rng = np.random.default_rng(6)
    v, p = random_dists(rng, 500, 5)
    for eps in [0.2, 0.6]:
        q = CVaR(eps).worst_case(v, p)
        assert np.all(q <= p / eps + 1e-12)
        q = EVaR(eps).worst_case(v, p)
        with np.errstate(divide="ignore", invalid="ignore"):
            kl = np.where(q > 0, q * np.log(q / p), 0).sum(-1)
        assert np.all(kl <= math.log(1 / eps) + 1e-8)


@pytest.mark.parametrize("risk", ALL, ids=IDS)
def test_worst_case_is_subgradient(risk):
    # rho(w) >= rho(v) + <q_v, w - v> for all w
    rng = np.random.default_rng(7)
    v, p = random_dists(rng, 300, 4)
    w = v + rng.normal(size=v.shape)
    val, q = risk.value_and_worst_case(v, p)
    assert np.all(risk.value(w, p) >= val + (q * (w - v)).sum(-1) - 1e-9)


def test_envelope_rejects_outside_points():
    p = np.array([0.5, 0.5])
    assert CVaR(0.5).in_envelope([0.0, 1.0], p)  # q <= p/eps = 1: inside
    assert not CVaR(0.6).in_envelope([0.0, 1.0], p)
    assert not EVaR(0.6).in_envelope([0.0, 1.0], p)  # KL = ln 2 > ln(1/0.6)
    assert not Expectation().in_envelope([0.4, 0.6], p)
    assert not MeanSemideviation(0.1).in_envelope([0.2, 0.8], p)


# ----------------------------------------------------------------------------- coherence (hypothesis)
K = 4
finite = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
vecs = arrays(np.float64, K, elements=finite)
probs = arrays(np.float64, K, elements=st.floats(0, 1)).filter(lambda a: a.sum() > 0.1).map(lambda a: a / a.sum())
measures = st.sampled_from(ALL)


@settings(max_examples=150, deadline=None)
@given(measures, vecs, vecs, probs)
def test_monotone(risk, v, d, p):
    w = v + np.abs(d)
    assert risk.value(w, p) >= risk.value(v, p) - 1e-9 * (1 + np.abs(v).max() + np.abs(w).max())


@settings(max_examples=150, deadline=None)
@given(measures, vecs, finite, probs)
def test_translation_invariant(risk, v, c, p):
    assert risk.value(v + c, p) == pytest.approx(risk.value(v, p) + c, abs=1e-8 * (1 + np.abs(v).max() + abs(c)))


@settings(max_examples=150, deadline=None)
@given(measures, vecs, st.floats(0, 50), probs)
def test_positively_homogeneous(risk, v, beta, p):
    assert risk.value(beta * v, p) == pytest.approx(
        beta * risk.value(v, p), abs=1e-8 * (1 + beta) * (1 + np.abs(v).max())
    )


@settings(max_examples=150, deadline=None)
@given(measures, vecs, vecs, st.floats(0, 1), probs)
def test_convex_and_subadditive(risk, v, w, lam, p):
    tol = 1e-8 * (1 + np.abs(v).max() + np.abs(w).max())
    assert risk.value(lam * v + (1 - lam) * w, p) <= lam * risk.value(v, p) + (1 - lam) * risk.value(w, p) + tol
    assert risk.value(v + w, p) <= risk.value(v, p) + risk.value(w, p) + tol


@settings(max_examples=100, deadline=None)
@given(measures, vecs, probs)
def test_between_mean_and_max(risk, v, p):
    val = risk.value(v, p)
    tol = 1e-9 * (1 + np.abs(v).max())
    assert (v * p).sum() - tol <= val <= v[p > 0].max() + tol


# ----------------------------------------------------------------------------- batching and validation
@pytest.mark.parametrize("risk", ALL, ids=IDS)
def test_batched_shapes(risk):
    rng = np.random.default_rng(8)
    v = rng.normal(size=(3, 4, 5))
    p = rng.dirichlet(np.ones(5), size=(3, 4))
    out = risk.value(v, p)
    assert out.shape == (3, 4)
    flat = risk.value(v.reshape(-1, 5), p.reshape(-1, 5))
    np.testing.assert_allclose(out.ravel(), flat)
    # broadcasting one distribution over many value vectors
    assert risk.value(v, p[0, 0]).shape == (3, 4)


def test_zero_probability_atoms_are_ignored():
    v = np.array([100.0, 1.0, 2.0])
    p = np.array([0.0, 0.5, 0.5])
    for r in ALL:
        assert r.value(v, p) == pytest.approx(r.value(v[1:], p[1:]))


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan"), "x", None])
@pytest.mark.parametrize("cls", [CVaR, EVaR])
def test_bad_level_raises(cls, bad):
    with pytest.raises(ValueError, match="eps"):
        cls(bad)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_bad_kappa_raises(bad):
    with pytest.raises(ValueError, match="kappa"):
        MeanSemideviation(bad)


def test_value_validates_inputs():
    r = CVaR(0.5)
    with pytest.raises(ValueError, match="sum to 1"):
        r.value([1.0, 2.0], [0.5, 0.6])
    with pytest.raises(ValueError, match="non-negative"):
        r.value([1.0, 2.0], [-0.5, 1.5])
    with pytest.raises(ValueError, match="last axis"):
        r.value([1.0, 2.0, 3.0], [0.5, 0.5])
    with pytest.raises(ValueError, match="NaN"):
        r.value([np.nan, 2.0], [0.5, 0.5])


def test_parse_risk():
    assert parse_risk("cvar:0.3") == CVaR(0.3)
    assert parse_risk("EVaR:0.7") == EVaR(0.7)
    assert parse_risk("e") == Expectation()
    assert parse_risk("max") == WorstCase()
    assert parse_risk("msd:0.5") == MeanSemideviation(0.5)
    for bad in ["cvar:1.5", "cvar", "foo:1", "cvar:x", "e:1"]:
        with pytest.raises(ValueError):
            parse_risk(bad)


def test_names_and_repr():
    assert CVaR(0.3).name == "CVaR_0.3" and repr(CVaR(0.3)) == "CVaR(eps=0.3)"
    assert EVaR(0.7).name == "EVaR_0.7"
    assert Expectation().name == "E"
    assert CVaR(0.3) != EVaR(0.3) and hash(CVaR(0.3)) == hash(CVaR(0.3))
    assert CVaR(0.3) != CVaR(0.3000001)  # equality is exact even where the repr rounds


@pytest.mark.parametrize("K", [1, 2, 3, 4, 5, 8, 9])
@pytest.mark.parametrize("risk", [CVaR(0.3), CVaR(0.05), CVaR(0.999), EVaR(0.7), EVaR(0.05), Expectation()], ids=repr)
def test_value_kernel_matches_the_dual_value(K, risk):
    """The value hook (a sorting network for CVaR, warm-started roots for EVaR, atoms first)
    agrees with the independent dual value <q*, v> of the worst-case hook (argsort for CVaR),
    ties and zero-probability atoms included."""
    rng = np.random.default_rng(K)
    v = np.round(rng.normal(size=(3000, K)) * 10, 1)  # rounding makes ties
    p = rng.dirichlet(np.ones(K), size=3000)
    if K > 1:
        p[::7, K // 2] = 0.0
        p /= p.sum(axis=1, keepdims=True)
    ref, _ = risk.value_and_worst_case(v, p)
    vT, pT = np.ascontiguousarray(v.T), np.ascontiguousarray(p.T)
    tol = 1e-12 * (1 + np.abs(v).max())
    val, warm = risk.value_kernel(vT, pT)
    assert np.abs(val - ref).max() <= tol
    assert np.abs(risk.value(v, p) - ref).max() <= tol
    if warm is not None:  # warm start from a perturbed problem's roots
        val2, _ = risk.value_kernel(vT * 1.01, pT, warm)
        assert np.abs(val2 - risk.value_and_worst_case(v * 1.01, p)[0]).max() <= 1.01 * tol


@pytest.mark.parametrize("risk", [*ALL_MEASURES, CVaR(0.5), EVaR(0.05)], ids=repr)
def test_confines_is_exactly_rho_of_the_indicator_equal_to_one(risk):
    """The robust attractor's structural test agrees with the closed form of rho(1_B): for E and
    MSD 1 iff P(B) = 1, for CVaR_eps and EVaR_eps iff P(B) >= eps, for the worst case iff P(B) > 0
    -- with no tolerance: an exit of probability 1e-12 still escapes E."""
    m = np.array([0.0, 1e-12, 0.05, 0.3, 0.3 - 1e-15, 0.5, 0.7, 1 - 1e-12, 1.0])
    exact = risk.value(np.stack([np.ones_like(m), np.zeros_like(m)], -1), np.stack([m, 1 - m], -1))
    expected = {"E": m == 1, "max": m > 0}.get(risk.name)
    if expected is None:
        eps = getattr(risk, "eps", 1.0)
        expected = (m == 1) if isinstance(risk, MeanSemideviation) or eps == 1.0 else (m >= eps)
    assert np.array_equal(risk.confines(m, m == 1, m > 0), expected)
    # and it is what the values say: rho(1_B) is 1 exactly on the confined masses, and below 1
    # elsewhere (MSD_1 at P(B) = 1 - 1e-12 is 1 - 1e-24, which rounds to 1: the structural
    # test is right where the floating-point value cannot tell)
    assert np.all(exact[expected] == 1.0)
    assert np.all((exact < 1.0)[~expected & (m < 1 - 1e-9)])


def test_the_default_confines_evaluates_the_indicator():
    class Plain(CVaR):  # CVaR's value, the base class's confines
        confines = RiskMeasure.confines

    m = np.array([0.0, 0.2, 0.3, 0.31, 1.0])
    assert np.array_equal(Plain(0.3).confines(m, m == 1, m > 0), CVaR(0.3).confines(m, m == 1, m > 0))


# ----------------------------------------------------------------------------- the public protocol
class MixedMeasure(RiskMeasure):
    r"""A new coherent measure written against the documented hooks only:
    :math:`\lambda \mathbb E + (1 - \lambda) \max`, whose envelope is
    :math:`\{\lambda p + (1 - \lambda) r : r \text{ a distribution on the support of } p\}`."""

    def __init__(self, lam):
        self.lam = float(lam)
        self.name = f"mix_{self.lam:g}"

    def worst_case_kernel(self, v, p, warm=None):
        vmax = np.where(p > 0, v, -np.inf).max(axis=-1, keepdims=True)
        r = np.where((p > 0) & (v == vmax), p, 0.0)
        q = self.lam * p + (1 - self.lam) * r / r.sum(axis=-1, keepdims=True)
        return (q * v).sum(axis=-1), q, None

    def envelope_contains(self, q, p, atol):
        return np.all(q >= self.lam * p - atol, axis=-1)


@pytest.mark.parametrize("lam", [0.25, 0.5, 1.0])
def test_a_new_measure_needs_only_the_documented_hooks(lam):
    from ssprisk.model.examples import one_state_example, random_ssp

    risk = MixedMeasure(lam)
    rng = np.random.default_rng(0)
    v, p = random_dists(rng, 500, 4)
    expected = lam * (v * p).sum(-1) + (1 - lam) * WorstCase().value(v, p)
    np.testing.assert_allclose(risk.value(v, p), expected, rtol=1e-12, atol=1e-12)
    checks = coherence_check(risk)
    assert checks.pop("in_envelope") and max(checks.values()) < 1e-12
    # One state, cost 1, stays w.p. 0.5: J = 1 + lam J/2 + (1 - lam) J, so J* = 2 / lam, and the
    # robust certificate's bound tau c / (1 - u_1) with u_1 = 1 - lam/2 is tight.
    ssp = one_state_example()
    cert = robust_certificate(ssp, risk)
    assert cert.finite and cert.bound == pytest.approx(2 / lam, rel=1e-12)
    for method in ("newton", "pi", "vi"):
        sol = solve(ssp, risk, method=method, tol=1e-12)
        assert sol.converged and sol.value_at() == pytest.approx(2 / lam, rel=1e-9)
    # and on a random SSP the three methods agree
    big = random_ssp(30, 3, 4, seed=1)
    J = [solve(big, risk, method=m, tol=1e-12).J for m in ("newton", "pi", "vi")]
    np.testing.assert_allclose(J[0], J[1], rtol=1e-9)
    np.testing.assert_allclose(J[2], J[1], rtol=1e-8)


# ----------------------------------------------------------------------------- input hygiene
@pytest.mark.parametrize("cls", [CVaR, EVaR, MeanSemideviation])
def test_bool_is_not_a_level(cls):
    with pytest.raises(ValueError, match="bool"):
        cls(True)


def test_names_are_exact():
    assert CVaR(1 - 1e-12).name == "CVaR_0.999999999999" and CVaR(1 - 1e-12) != CVaR(1.0)
    assert CVaR(1.0).name == "CVaR_1" and EVaR(0.7).name == "EVaR_0.7" and repr(CVaR(0.3)) == "CVaR(eps=0.3)"
    assert EVaR(0.1 + 0.2).name == "EVaR_0.30000000000000004"


def test_infinite_value_on_a_zero_probability_atom_does_not_matter():
    for r in ALL_MEASURES:
        assert r.value([np.inf, 1.0, 2.0], [0.0, 0.5, 0.5]) == pytest.approx(r.value([1.0, 2.0], [0.5, 0.5]))


def test_complex_values_are_rejected():
    with pytest.raises(ValueError, match="real numbers"):
        CVaR(0.3).value(np.array([1.0, 2.0]) + 1j, [0.5, 0.5])


@pytest.mark.parametrize("risk", [Expectation(), CVaR(0.3), EVaR(0.7), WorstCase(), MeanSemideviation(0.5)])
def test_parse_risk_reads_back_every_display_name(risk):
    assert parse_risk(risk.name) == risk and parse_risk(risk.name.upper()) == risk


# ----------------------------------------------------------------------------- bucketed kernels
@pytest.mark.parametrize("risk", ALL_MEASURES, ids=lambda r: r.name)
@pytest.mark.parametrize("seed", range(3))
def test_bucketed_kernel_equals_the_padded_kernel(risk, seed):
    """Pairs evaluated in width buckets on trimmed atoms give the padded kernel's values."""
    from ssprisk.operators.bellman import kernel_values

    rng = np.random.default_rng(seed)
    K, n = 40, 600
    widths = np.where(rng.random(n) < 0.8, rng.integers(1, 4, n), rng.integers(1, K + 1, n))
    p = rng.random((n, K)) * (np.arange(K) < widths[:, None])
    p[np.arange(n), widths - 1] += 0.1  # the last atom of each width is positive
    p /= p.sum(axis=1, keepdims=True)
    v = rng.random((n, K)) * 100 * (p > 0)
    vT, pT = np.ascontiguousarray(v.T), np.ascontiguousarray(p.T)
    assert K * n >= 2 * widths.sum()  # enough padding that the buckets are used
    ref, _ = risk.value_kernel(vT, pT)
    got, _ = kernel_values(risk, vT, pT, widths)
    assert np.allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert np.allclose(got, risk.value(v, p), rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- CVaR's sorting network
def _cvar_by_row_sort(v, p, eps):
    """CVaR row by row: stable sort by decreasing value, then fill p / eps greedily."""
    out = np.empty(len(v))
    for i, (vi, pi) in enumerate(zip(v, p, strict=True)):
        order = np.argsort(-vi, kind="stable")
        room, total = eps, 0.0
        for k in order:
            take = min(pi[k], max(room, 0.0))
            total += take * vi[k]
            room -= pi[k]
        out[i] = total / eps
    return out


@settings(max_examples=60, deadline=None)
@given(
    K=st.integers(1, 8),
    n=st.integers(1, 12),
    eps=st.sampled_from([0.05, 0.3, 0.5, 0.7, 0.99]),
    seed=st.integers(0, 2**31 - 1),
)
def test_cvar_value_by_the_sorting_network_is_the_sorted_fill(K, n, eps, seed):
    """Batches of up to 8 atoms go through the in-place network; with ties (values from a few
    integers) and null atoms it must give the plain per-row sorted fill, and leave its input alone."""
    rng = np.random.default_rng(seed)
    v = rng.integers(0, 4, (n, K)).astype(float) * 10.0 + (rng.random((n, K)) < 0.5)
    p = rng.dirichlet(np.ones(K), n)
    p[rng.random((n, K)) < 0.2] = 0.0
    p[:, 0] += 1.0 - p.sum(axis=1)  # rows sum to 1 again (atom 0 may become the only one)
    p = np.clip(p, 0.0, None)
    p /= p.sum(axis=1, keepdims=True)
    v0, p0 = v.copy(), p.copy()
    got = CVaR(eps).value(v, p)
    np.testing.assert_allclose(got, _cvar_by_row_sort(v, p, eps), rtol=1e-12, atol=1e-12 * v.max())
    assert np.array_equal(v, v0) and np.array_equal(p, p0)
    # the Bellman operator's atoms-first hook gives the same values
    val, _ = CVaR(eps).value_kernel(np.ascontiguousarray(v.T), np.ascontiguousarray(p.T))
    np.testing.assert_allclose(val, got, rtol=1e-15, atol=0.0)
