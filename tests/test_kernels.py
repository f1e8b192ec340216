"""The compiled kernels against the numpy code they replaced, kept here as the reference.

The kernels promise the numpy code's floating-point operations in its order, so the checks
are bitwise where that holds (the CVaR value for every width, the worst case for K <= 7) and
to round-off elsewhere; the closed form of CVaR is checked independently in test_risk.py.
"""

import numpy as np
import pytest

from ssprisk.kernels.risk import cvar_values, cvar_worst_case


def reference_cvar_values(vT, pT, eps):
    """The numpy CVaR value: a stable odd-even transposition network on whole vectors, then
    p / eps filled greedily from the largest value on (ssprisk before the kernels)."""
    K = vT.shape[0]
    vs, ps = [np.array(x) for x in vT], [np.array(x) for x in pT]
    for r in range(K):
        for i in range(r % 2, K - 1, 2):
            swap = vs[i] < vs[i + 1]
            vs[i], vs[i + 1] = np.where(swap, vs[i + 1], vs[i]), np.where(swap, vs[i], vs[i + 1])
            ps[i], ps[i + 1] = np.where(swap, ps[i + 1], ps[i]), np.where(swap, ps[i], ps[i + 1])
    before, total = np.zeros(vT.shape[1:]), np.zeros(vT.shape[1:])
    for vk, pk in zip(vs, ps, strict=True):
        total += np.clip(np.minimum(pk, eps - before), 0.0, None) * vk
        before += pk
    return total / eps


def reference_cvar_worst_case(v, p, eps):
    """The numpy CVaR maximizer by a stable argsort, and its value by einsum."""
    order = np.argsort(-v, axis=-1, kind="stable")
    ps = np.take_along_axis(p, order, axis=-1)
    before = np.cumsum(ps, axis=-1) - ps
    qs = np.clip(np.minimum(ps, eps - before), 0.0, None) / eps
    q = np.empty_like(qs)
    np.put_along_axis(q, order, qs, axis=-1)
    return np.einsum("...k,...k->...", q, v), q


def distributions(K: int, n: int, seed: int):
    """Rows with ties, null atoms, infinite values, widths from 1 on, more rows than a block."""
    rng = np.random.default_rng(seed)
    v = rng.integers(0, 4, (n, K)) * rng.choice([1.0, 0.1, 1e3, 1e-300], size=(n, K))
    v += rng.random((n, K)) * (rng.random((n, 1)) < 0.5)  # half the rows without ties
    p = rng.dirichlet(np.ones(K), size=n)
    p[rng.random((n, K)) < 0.2] = 0.0
    p[:, 0] += 1e-3
    p /= p.sum(axis=1, keepdims=True)
    v[(rng.random((n, K)) < 0.02) & (p > 0)] = np.inf
    return v, p


@pytest.mark.parametrize("K", [1, 2, 3, 5, 7, 8, 11])
@pytest.mark.parametrize("eps", [0.05, 0.3, 0.999])
def test_cvar_kernels_equal_the_numpy_code(K, eps):
    v, p = distributions(K, 700, seed=K)
    with np.errstate(invalid="ignore"):  # inf * 0 on an unfilled infinite atom: NaN in both
        ref_value = reference_cvar_values(v.T, p.T, eps)
        ref_wc, ref_q = reference_cvar_worst_case(v, p, eps)
    np.testing.assert_array_equal(cvar_values(v.T, p.T, eps), ref_value)
    value, q = cvar_worst_case(v, p, eps)
    np.testing.assert_array_equal(q, ref_q)
    finite = np.isfinite(ref_wc)
    np.testing.assert_array_equal(np.isfinite(value), finite)
    if K <= 7:
        np.testing.assert_array_equal(value, ref_wc)
    else:  # einsum's order of summation beyond seven atoms is its own
        np.testing.assert_allclose(value[finite], ref_wc[finite], rtol=4 * K * np.finfo(float).eps)


def test_cvar_kernels_take_any_layout_and_read_only_arrays():
    v, p = distributions(5, 300, seed=1)
    v[~np.isfinite(v)] = 7.0
    base = cvar_values(np.ascontiguousarray(v.T), np.ascontiguousarray(p.T), 0.3)
    ro_v, ro_p = v.T.copy(), p.T.copy()
    ro_v.flags.writeable = ro_p.flags.writeable = False
    np.testing.assert_array_equal(cvar_values(v.T, p.T, 0.3), base)  # strided views
    np.testing.assert_array_equal(cvar_values(ro_v, ro_p, 0.3), base)
    assert cvar_values(np.empty((5, 0)), np.empty((5, 0)), 0.3).shape == (0,)
