"""The compiled kernels against numpy references written here, within stated error bounds.

Each reference computes the same quantity by other means (a stable ``argsort``, ``cumsum`` and
``einsum`` for CVaR; a gather, ``sum`` and ``argmin`` for a budget level; ``np.add.at`` for the
mass pushes; a layered Kahn for the longest paths), so the two agree to round-off, which the
tests bound by a few ulps times the number of terms; integer results agree exactly. The entropic
kernels keep numpy's order of summation and are checked to the bit (their module says so). The closed
form of CVaR is checked independently in test_risk.py, EVaR there against 1-D minimization.
"""

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from ssprisk.kernels.entropic import erm_q_values, log_min_step
from ssprisk.kernels.graph import longest_paths
from ssprisk.kernels.levels import free_step_mass, level_step, push_mass
from ssprisk.kernels.risk import cvar_values, cvar_values_checked, cvar_worst_case, plainly_valid

U = np.finfo(float).eps / 2  # the unit round-off


def reference_cvar_worst_case(v, p, eps):
    """The CVaR maximizer of each row by a stable argsort and cumsum, and its value by einsum."""
    order = np.argsort(-v, axis=-1, kind="stable")
    ps = np.take_along_axis(p, order, axis=-1)
    before = np.cumsum(ps, axis=-1) - ps
    qs = np.clip(np.minimum(ps, eps - before), 0.0, None) / eps
    q = np.empty_like(qs)
    np.put_along_axis(q, order, qs, axis=-1)
    return np.einsum("...k,...k->...", q, v), q


def cvar_tolerance(v, q, eps):
    """A bound on the difference of two CVaR values of the rows computed in different orders:
    the mass above an atom is within K u of exact in either, which moves the weight of the atom
    where the fill stops by K u / eps, and the sum of K terms adds K u of their magnitude."""
    K = v.shape[-1]
    with np.errstate(invalid="ignore"):
        scale = (q * np.abs(v)).sum(axis=-1) + np.abs(v).max(axis=-1) / eps
    return 4 * (K + 1) * U * scale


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
def test_cvar_kernels_agree_with_argsort_cumsum_einsum(K, eps):
    v, p = distributions(K, 700, seed=K)
    with np.errstate(invalid="ignore"):  # inf * 0 on an unfilled infinite atom: NaN in both
        ref_value, ref_q = reference_cvar_worst_case(v, p, eps)
    value, q = cvar_worst_case(v, p, eps)
    # the weights: only the atom where the fill stops carries eps - P(above), within (K + 1) u
    np.testing.assert_allclose(q, ref_q, rtol=0, atol=2 * (K + 1) * U / eps)
    assert np.all(q >= 0) and np.all(q <= p / eps * (1 + 2 * U))
    finite = np.isfinite(ref_value)
    tol = cvar_tolerance(np.where(np.isfinite(v), v, 0.0), ref_q, eps)[finite]
    for got in (value, cvar_values(v.T, p.T, eps)):
        np.testing.assert_array_equal(got[~finite], ref_value[~finite])  # inf or NaN alike
        assert np.all(np.abs(got[finite] - ref_value[finite]) <= tol)


@pytest.mark.parametrize("K", [1, 5, 9])
def test_the_cvar_kernels_compute_one_value(K):
    """The value of the worst case is the value of cvar_values, to the bit: the same sum."""
    v, p = distributions(K, 600, seed=10 + K)
    v[~np.isfinite(v)] = 3.0
    np.testing.assert_array_equal(cvar_worst_case(v, p, 0.2)[0], cvar_values(v.T, p.T, 0.2))


def test_cvar_kernels_take_any_layout_and_read_only_arrays():
    v, p = distributions(5, 300, seed=1)
    v[~np.isfinite(v)] = 7.0
    base = cvar_values(np.ascontiguousarray(v.T), np.ascontiguousarray(p.T), 0.3)
    ro_v, ro_p = v.T.copy(), p.T.copy()
    ro_v.flags.writeable = ro_p.flags.writeable = False
    np.testing.assert_array_equal(cvar_values(v.T, p.T, 0.3), base)  # strided views
    np.testing.assert_array_equal(cvar_values(ro_v, ro_p, 0.3), base)
    assert cvar_values(np.empty((5, 0)), np.empty((5, 0)), 0.3).shape == (0,)


def test_plainly_valid_is_the_common_case_only():
    v, p = distributions(4, 50, seed=2)
    v = np.where(np.isfinite(v), v, 1.0)
    q = np.full_like(p, 0.25)
    assert plainly_valid(v, q, 1e-12)
    assert not plainly_valid(v, p, 1e-12)  # null atoms: the full checks decide
    bad = q.copy()
    bad[7, 1] += 1e-6
    assert not plainly_valid(v, bad, 1e-9)
    w = v.copy()
    w[3, 2] = np.nan
    assert not plainly_valid(w, q, 1e-12)
    nan_p = q.copy()
    nan_p[0, 0] = np.nan
    assert not plainly_valid(v, nan_p, 1e-12)
    assert not plainly_valid(np.empty((0, 4)), np.empty((0, 4)), 1e-12)


@pytest.mark.parametrize("K", [1, 3, 7, 8, 13, 21])
@pytest.mark.parametrize("maximize", [False, True])
def test_level_step_agrees_with_gather_sum_argmin(K, maximize):
    """One budget level against numpy's gather, product, sum over the atoms and arg-optimum: the
    values within K u of the sum of their nonnegative terms, the actions equal wherever the
    optimum is clear of the runner-up by more than that, and exact ties to the first action."""
    rng = np.random.default_rng(K)
    S, A, m = 60, 4, 500
    flat = np.exp(rng.normal(size=m) * 6)
    flat[rng.integers(0, m, 10)] = 0.0
    gather = rng.integers(0, m, (S, A, K))
    weight = rng.random((S, A, K)) * (rng.random((S, A, K)) < 0.8)
    allowed = rng.random((S, A)) < 0.8
    allowed[:, 2] |= ~allowed.any(axis=1)
    allowed[5] = False  # no action: the worst value, action 0
    allowed[7] = True
    weight[7, 3, 0], flat[gather[7, 3, 0]] = 1.0, 1.0  # a positive sum
    weight[7, :2] = weight[7, 3]  # exact ties: the same terms in the same order, and the optimum
    gather[7, :2] = gather[7, 3]
    weight[7, 2] = weight[7, 3] * (0.5 if maximize else 2.0)
    gather[7, 2] = gather[7, 3]
    worst = -np.inf if maximize else np.inf
    terms = weight * flat[gather]
    sums = terms.sum(axis=2)
    level = np.where(allowed, sums, worst)
    tol = 2 * K * U * sums  # both sums within K u of the exact one: nonnegative terms
    act = np.argmax(level, axis=1) if maximize else np.argmin(level, axis=1)
    rows = np.arange(S)
    value, action = level_step(flat, gather, weight, allowed, worst, maximize)
    live = allowed.any(axis=1)
    assert not live[5] and value[5] == worst and action[5] == 0
    assert np.all(allowed[rows, action][live])
    assert np.all(np.abs(value[live] - level[rows, act][live]) <= tol[rows, act][live])
    others = np.where(np.arange(A) == act[:, None], np.nan, level)
    runner = np.nanmax(others, axis=1) if maximize else np.nanmin(others, axis=1)
    with np.errstate(invalid="ignore"):  # worst - worst at state 5
        clear = np.abs(level[rows, act] - runner) > 4 * tol.max(axis=1)
    assert clear.sum() > S // 2  # the check below has something to check
    np.testing.assert_array_equal(action[clear], act[clear])
    assert action[7] == 0  # the tie of actions 0, 1, 3 goes to the first


def test_push_mass_and_free_step_mass_agree_with_add_at():
    """Both pushes against np.add.at: every cell within n u of its value, n the flows it gets
    (all nonnegative)."""
    rng = np.random.default_rng(5)
    S, K, ring = 80, 5, 4
    succ = rng.integers(0, S, (S, K)).astype(np.int32)
    prob = rng.dirichlet(np.ones(K), size=S) * (rng.random((S, 1)) < 0.9)
    steps = rng.integers(0, ring, (S, K))
    y = rng.random(S) * (rng.random(S) < 0.6)
    pending = rng.random((ring, S))
    expected, count = pending.copy(), np.ones((ring, S))
    flow = y[:, None] * prob
    pay = (y[:, None] > 0) & (steps > 0) & (flow > 0)
    np.add.at(expected, ((3 + steps[pay]) % ring, succ[pay]), flow[pay])
    np.add.at(count, ((3 + steps[pay]) % ring, succ[pay]), 1.0)
    push_mass(y, succ, prob, steps, 3, pending)
    assert np.all(np.abs(pending - expected) <= 2 * count * U * expected)
    assert count.max() > 3  # some cells add several flows

    absorbing = rng.random(S) < 0.2
    holding = np.flatnonzero((y > 0) & ~absorbing)
    free = (steps[holding] == 0) & (prob[holding] > 0)
    expected, count = y.copy(), np.ones(S)
    np.add.at(expected, succ[holding][free], (y[holding, None] * prob[holding])[free])
    np.add.at(count, succ[holding][free], 1.0)
    got = free_step_mass(y, succ, prob, steps, absorbing)
    assert np.all(np.abs(got - expected) <= 2 * count * U * expected)
    assert np.any(got != y)  # some mass moved


def entropic_rows(seed: int, K: int = 5):
    """A random (S, A, K) model with goal atoms, null atoms, unusable actions and infinite values."""
    rng = np.random.default_rng(seed)
    S, A = 40, 3
    succ = rng.integers(0, S, (S, A, K)).astype(np.int32)
    p = rng.dirichlet(np.ones(K), size=(S, A)) * (rng.random((S, A, K)) < 0.8)
    p /= np.maximum(p.sum(axis=2, keepdims=True), 1e-300)
    live = p > 0
    cost = np.where(live, rng.integers(1, 4, (S, A, K)) * 1.0, 0.0)
    allowed = rng.random((S, A)) < 0.85
    is_goal = np.zeros(S, bool)
    is_goal[:3] = True
    V = rng.random(S) * 50
    V[5] = np.inf
    return succ, p, cost, live, allowed, is_goal, V, np.arange(3, S)


@pytest.mark.parametrize("beta", [1e-6, 0.05, 2.0])
@pytest.mark.parametrize("K", [5, 9])
def test_erm_q_values_match_the_numpy_code(beta, K):
    succ, p, cost, live, allowed, is_goal, V, st = entropic_rows(K, K)
    x = np.where(live[st], cost[st] + np.where(is_goal[succ[st]], 0.0, V[succ[st]]), -np.inf)
    top = np.max(x, axis=2)
    ok = np.isfinite(top)
    d = np.where(live[st] & ok[..., None], x - np.where(ok, top, 0.0)[..., None], 0.0)
    S = np.sum(p[st] * np.expm1(beta * d), axis=2)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        q = np.where(ok & allowed[st], top + np.log1p(S) / beta, np.inf)
        w = np.where(live[st] & ok[..., None], p[st] * np.exp(beta * (x - np.where(ok, top, 0)[..., None])), 0)
        tilted = w / np.where(w.sum(axis=2, keepdims=True) > 0, w.sum(axis=2, keepdims=True), 1.0)
    Q, S_k, top_k, q_k = erm_q_values(st, succ, p, cost, live, allowed, is_goal, V, beta, True)
    # the kernel's sums run in another order than numpy's pairwise ones: equal to the round-off of K
    # terms of one sign, (K - 1)u relative, and Q to a few ulps of its terms (the bound of q_values)
    u = np.finfo(float).eps
    np.testing.assert_array_equal(np.isinf(Q), np.isinf(q))
    fin = np.isfinite(q)
    np.testing.assert_allclose(Q[fin], q[fin], rtol=4 * K * u, atol=0)
    usable = allowed[st]  # S is only computed (and read) on the usable actions
    np.testing.assert_allclose(S_k[usable], S[usable], rtol=K * u, atol=0)
    np.testing.assert_array_equal(top_k, top)
    np.testing.assert_allclose(q_k, tilted, rtol=2 * K * u, atol=0)
    if K < 8:  # numpy sums fewer than 8 terms in order: the same numbers
        np.testing.assert_array_equal(Q, q)
        np.testing.assert_array_equal(S_k[usable], S[usable])
    assert erm_q_values(st, succ, p, cost, live, allowed, is_goal, V, beta, False)[3].size == 0


@pytest.mark.parametrize("beta", [0.01, 1.5])
def test_log_min_step_matches_the_numpy_code(beta):
    succ, p, cost, _, allowed, is_goal, V, st = entropic_rows(3)
    y = -np.random.default_rng(1).random(V.size) * 30
    y[is_goal] = -np.inf
    y[7] = -np.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        logp = np.log(p)
        z = logp[st] + beta * cost[st] + np.where(is_goal[succ[st]], -np.inf, y[succ[st]])
        m = np.max(z, axis=2)
        fin = np.isfinite(m)
        lse = np.where(fin, m + np.log(np.exp(z - np.where(fin, m, 0.0)[..., None]).sum(axis=2)), -np.inf)
    expected = np.full(y.size, -np.inf)
    expected[st] = np.where(allowed[st], lse, np.inf).min(axis=1)
    out = np.full(y.size, -np.inf)
    log_min_step(st, succ, logp, cost, is_goal, y, beta, allowed, out)
    np.testing.assert_array_equal(out, expected)


def reference_longest_paths(edges: sp.csr_array) -> np.ndarray:
    """Kahn's algorithm layer by layer (ssprisk before the kernels): a state is placed one layer
    after its last distinct successor."""
    remaining = np.diff(edges.indptr).astype(np.int64)
    back = edges.T.tocsr()
    h = np.full(edges.shape[0], np.inf)
    frontier = np.flatnonzero(remaining == 0)
    h[frontier] = 0.0
    depth = 0
    while frontier.size:
        depth += 1
        preds = np.concatenate([back.indices[back.indptr[u] : back.indptr[u + 1]] for u in frontier])
        preds, counts = np.unique(preds, return_counts=True)
        remaining[preds] -= counts
        frontier = preds[remaining[preds] == 0]
        h[frontier] = depth
    return h


@pytest.mark.parametrize("seed", range(6))
def test_longest_paths_equal_the_layered_kahn(seed):
    """On random graphs, acyclic (edges to higher states only) and with a few back edges."""
    rng = np.random.default_rng(seed)
    S = 300
    src = rng.integers(0, S, 900)
    dst = np.where(rng.random(900) < 0.97 if seed % 2 else True, np.minimum(src + rng.integers(1, 20, 900), S - 1),
                   rng.integers(0, S, 900))  # fmt: skip
    keep = dst != src
    edges = sp.csr_array((np.ones(keep.sum(), np.int8), (src[keep], dst[keep])), shape=(S, S))
    edges.sum_duplicates()
    back = edges.T.tocsr()
    h = longest_paths(np.diff(edges.indptr), back.indptr, back.indices)
    np.testing.assert_array_equal(h, reference_longest_paths(edges))
    assert (seed % 2 == 0) == bool(np.isfinite(h).all())  # acyclic iff every state is placed


@pytest.mark.parametrize("K", [1, 4, 5, 9])
def test_checked_cvar_values_are_the_kernel_s_or_refuse(K):
    """The validating pass of CVaR.value: the atoms-first kernel's values to the bit on valid
    rows, and a refusal (the full checks then decide) on any row that is not the common case."""
    rng = np.random.default_rng(K)
    v = rng.integers(0, 5, (1000, K)) * rng.random((1000, 1)) * 10
    p = rng.dirichlet(np.ones(K), size=1000) * 0.99 + 0.01 / K
    values, ok = cvar_values_checked(v, p, 0.3, 1e-9)
    assert ok and np.array_equal(values, cvar_values(v.T, p.T, 0.3))
    for bad in ("zero", "nan", "sum"):
        w, q = v.copy(), p.copy()
        if bad == "zero":
            q[600, 0] = 0.0
        elif bad == "nan":
            w[999, K - 1] = np.nan
        else:
            q[3] *= 1.0 + 1e-6
        assert not cvar_values_checked(w, q, 0.3, 1e-9)[1], bad
    assert not cvar_values_checked(np.empty((0, K)), np.empty((0, K)), 0.3, 1e-9)[1]


def test_cvar_value_takes_the_checked_pass_and_the_full_checks_alike():
    """CVaR.value gives the same values whether its input takes the fused pass (float64, one
    shape, plainly valid) or the full validation (null atoms, lists, broadcasting)."""
    from ssprisk import CVaR

    rng = np.random.default_rng(3)
    v = rng.random((50, 4)) * 10
    p = rng.dirichlet(np.ones(4), size=50)
    r = CVaR(0.4)
    fast = r.value(v, p)
    np.testing.assert_array_equal(fast, cvar_values(v.T, p.T, 0.4))
    np.testing.assert_array_equal(r.value(v.tolist(), p.tolist()), fast)  # lists: float64 all the same
    np.testing.assert_array_equal(r.value(v.astype(np.float32).astype(np.float64), p), r.value(v.astype(np.float32), p))
    q = p.copy()
    q[:, 3] = 0.0
    q /= q.sum(axis=1, keepdims=True)
    np.testing.assert_array_equal(r.value(v, q), cvar_values(np.where(q > 0, v, 0.0).T, q.T, 0.4))
    assert r.value(v[0], p[0]).shape == ()
    np.testing.assert_array_equal(
        r.value(v[:, None, :], p[0]), cvar_values(v.T, np.broadcast_to(p[0], v.shape).T, 0.4)[:, None]
    )
    with pytest.raises(ValueError, match="sum to 1"):
        r.value(v, p * 1.1)


HELD_BACK = """
import signal
from numba.extending import overload
from ssprisk.kernels._jit import kernel

def interrupt():
    pass

@overload(interrupt)
def _interrupt_while_typing():
    signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of a compilation
    return lambda: None

def twice(x):
    interrupt()
    return 2.0 * x

k = kernel()(twice)
try:
    k(1.5)
    print("no interrupt")
except KeyboardInterrupt:
    print("interrupted after", len(k.signatures), "signature(s)")
print(k(1.5))
"""


def test_a_ctrl_c_during_compilation_is_held_back_until_the_kernel_is_compiled(tmp_path):
    """A SIGINT inside numba's compilation (here from the typing of an overload; in practice in
    an LLVM callback, where it was dropped and numba then failed) is raised right after the
    compilation ends: the kernel is usable, and the interrupt still arrives."""
    script = tmp_path / "held_back.py"  # numba caches functions of files only
    script.write_text(HELD_BACK, encoding="utf-8")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))  # an empty cache: the call compiles
    res = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=120,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split("\n")[:2] == ["interrupted after 1 signature(s)", "3.0"]
