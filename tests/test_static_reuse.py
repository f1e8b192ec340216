"""The shortcuts of the static ERM/EVaR solve against the plain computation they replace: a policy's
factorization updated for another policy (Woodbury) against a fresh one, the worklist pruning of
the divergence certificate against the pruning by whole passes, the kernels of the rescaled system
and of the horizons' expectations against numpy, and the tilted kernels shared by both bounds."""

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from test_kernels import entropic_rows

import ssprisk
from ssprisk.kernels.entropic import expected_over_atoms, log_min_step, policy_system
from ssprisk.rover.grid import RoverGrid
from ssprisk.static import certificates, exponential
from ssprisk.static.certificates import certify_lower, certify_upper, infinite_certificate
from ssprisk.static.entropic import solve_erm
from ssprisk.static.exponential import EntropicModel, LowRank, evaluate_exponential
from ssprisk.static.grid import usable


@pytest.fixture(scope="module")
def rover():
    ssp = RoverGrid(12, 12, seed=3).ssp
    sol_e = ssprisk.solve(ssp, "e")
    return EntropicModel.build(ssp, sol_e.J, usable(ssp, sol_e.J)), sol_e.policy


def test_a_low_rank_update_solves_the_changed_system(rover):
    """Woodbury from the LU of A against a fresh solve of A + U D, U the unit columns of the rows."""
    rng = np.random.default_rng(0)
    n = 60
    A = sp.random_array((n, n), density=0.08, random_state=1) + sp.eye_array(n) * 4
    rows = np.array([3, 17, 40])
    D = sp.random_array((3, n), density=0.2, random_state=2).tocsr()
    U = sp.csc_array((np.ones(3), (rows, np.arange(3))), shape=(n, 3))
    lr = LowRank(spla.splu(sp.csc_array(A)), rows, D, np.zeros(n, np.int64))
    b = rng.random(n)
    expected = spla.spsolve(sp.csc_array(A + U @ D), b)
    np.testing.assert_allclose(lr.solve(b), expected, rtol=1e-12)
    assert lr.cond < 1e8


def test_an_updated_factor_evaluates_a_policy_as_a_fresh_one(rover):
    """The evaluation of a policy from another policy's factor (at the same beta) against the one
    that factorizes its own system: the same values, and both bounds within their widths."""
    model, policy0 = rover
    beta = 0.05
    r0 = solve_erm(model, beta, policy0, tol=1e-10)
    other = solve_erm(model, 0.01, policy0, tol=1e-10).policy  # proper, and different on a few states
    changed = int((other[model.states] != r0.policy[model.states]).sum())
    assert 0 < changed <= exponential.LOW_RANK_MAX
    V0, f0 = evaluate_exponential(model, r0.policy, beta, r0.V)
    fresh, f_fresh = evaluate_exponential(model, other, beta, V0)
    upd, f_upd = evaluate_exponential(model, other, beta, V0, f0)
    assert isinstance(f_upd.lu, LowRank) and not isinstance(f_fresh.lu, LowRank)
    assert np.all(np.isfinite(fresh[model.states])) and np.all(np.isfinite(upd[model.states]))
    np.testing.assert_allclose(upd, fresh, rtol=1e-12)
    hi_f, hi_u = certify_upper(model, fresh, beta, other, f_fresh), certify_upper(model, upd, beta, other, f_upd)
    lo_f = certify_lower(model, fresh, beta, other, single=True, factor=f_fresh)
    lo_u = certify_lower(model, upd, beta, other, single=True, factor=f_upd)
    assert lo_f <= fresh[model.start] <= hi_f and lo_u <= upd[model.start] <= hi_u
    assert max(lo_f, lo_u) <= min(hi_f, hi_u)  # the two brackets overlap: the same ERM


def test_an_update_to_an_improper_policy_falls_back_to_a_fresh_factorization(rover):
    """Other actions at a few states close a cycle without the goal: every value is infinite, by
    the updated factor (whose solve is then redone) as by a fresh one."""
    model, policy0 = rover
    beta = 0.05
    r0 = solve_erm(model, beta, policy0, tol=1e-10)
    V0, f0 = evaluate_exponential(model, r0.policy, beta, r0.V)
    other = r0.policy.copy()
    for s in model.states[:: max(1, model.states.size // 8)]:
        acts = np.flatnonzero(model.allowed[s])
        alt = acts[acts != other[s]]
        if alt.size:
            other[s] = alt[0]
    fresh, _ = evaluate_exponential(model, other, beta, V0)
    upd, f_upd = evaluate_exponential(model, other, beta, V0, f0)
    assert np.isinf(fresh[model.start])  # the model this test needs
    np.testing.assert_array_equal(upd, fresh)
    assert f_upd is None or not isinstance(f_upd.lu, LowRank)


def test_solve_erm_with_and_without_updates_gives_the_same_bracket(rover, monkeypatch):
    model, policy0 = rover
    for beta in (0.02, 0.08):
        with_updates = solve_erm(model, beta, policy0, tol=1e-10)
        monkeypatch.setattr(exponential, "LOW_RANK_MAX", 0)
        fresh = solve_erm(model, beta, policy0, tol=1e-10)
        monkeypatch.undo()
        assert with_updates.status == fresh.status == "optimal"
        assert max(with_updates.lower, fresh.lower) <= min(with_updates.upper, fresh.upper)
        np.testing.assert_allclose(with_updates.value, fresh.value, rtol=1e-12)


def test_the_shared_tilted_kernels_are_the_bounds_own(rover):
    model, policy0 = rover
    beta = 0.05
    r = solve_erm(model, beta, policy0, tol=1e-10)
    tilt = (model.states, *model.tilted(r.V, beta, model.states))
    assert certify_upper(model, r.V, beta, r.policy, tilt=tilt) == certify_upper(model, r.V, beta, r.policy)
    assert certify_lower(model, r.V, beta, r.policy, tilt=tilt) == certify_lower(model, r.V, beta, r.policy)
    with pytest.raises(ValueError, match="tilt"):
        certify_upper(model, r.V, beta, r.policy, tilt=(model.states[:3], *(t[:3] for t in tilt[1:])))


def prune_by_passes(st, succ, logp, cost, is_goal, y, beta, allowed, log_lambda):
    """The pruning by whole passes (ssprisk before the worklist): drop every failing state, again."""
    keep = np.isfinite(y) & ~is_goal
    while keep.any():
        yk = np.where(keep, y, -np.inf)
        z = np.full(y.size, -np.inf)
        log_min_step(st, succ, logp, cost, is_goal, yk, beta, allowed, z)
        with np.errstate(invalid="ignore"):
            ok = keep & (z - yk >= log_lambda)
        if ok.sum() == keep.sum():
            return keep
        keep = ok
    return keep


def random_pruning(seed: int):
    succ, p, cost, _, allowed, is_goal, _, st = entropic_rows(seed, 4)
    with np.errstate(divide="ignore"):
        logp = np.log(p)
    y = -np.random.default_rng(seed).random(succ.shape[0]) * 0.3
    y[is_goal] = -np.inf
    y[np.random.default_rng(seed + 100).random(y.size) < 0.1] = -np.inf
    model = SimpleNamespace(states=st, succ=succ, cost=cost, is_goal=is_goal)
    return model, y, allowed, logp


def test_the_worklist_pruning_is_the_pruning_by_passes():
    sizes = []
    for beta in (0.02, 0.1, 0.5, 2.0):
        for seed in range(8):
            model, y, allowed, logp = random_pruning(seed)
            expected = prune_by_passes(
                model.states, model.succ, logp, model.cost, model.is_goal, y, beta, allowed, 1e-9
            )
            np.testing.assert_array_equal(certificates._prune(model, y, beta, allowed, logp), expected)
            sizes.append((int(expected.sum()), int((np.isfinite(y) & ~model.is_goal).sum())))
    assert any(0 < kept < candidates for kept, candidates in sizes)  # some prunings remove part of the set
    assert any(kept == 0 for kept, _ in sizes) and any(kept > 0 for kept, _ in sizes)


def test_the_divergence_certificate_is_unchanged_by_the_worklist():
    """Trap models (two_traps of test_static_certify): the states proved infinite, by the pruning of
    the package and by the pruning by passes."""
    from test_static_certify import two_traps

    ssp = two_traps()
    sol_e = ssprisk.solve(ssp, "e")
    model = EntropicModel.build(ssp, sol_e.J, usable(ssp, sol_e.J))
    proved = infinite_certificate(model, 0.6, 0.6 * sol_e.J, wanted=np.array([False, True, True, False]))
    assert proved[:3].all()
    assert not infinite_certificate(model, 0.1, 0.1 * sol_e.J)[model.start]  # finite below both


@pytest.mark.parametrize("weights", [True, False])
def test_policy_system_is_the_numpy_code(weights):
    succ, p, cost, live, _, is_goal, V, st = entropic_rows(4, 5)
    V = np.where(np.isfinite(V), V, 7.0)
    act = np.random.default_rng(2).integers(0, succ.shape[1], st.size)
    beta = 0.3
    s, a = st, act
    x = beta * (cost[s, a] + np.where(is_goal[succ[s, a]], 0.0, V[succ[s, a]]) - V[s, None])
    rhs = np.sum(np.where(live[s, a], p[s, a] * np.expm1(x), 0.0), axis=1)
    w = np.where(live[s, a], p[s, a] * np.exp(x), 0.0)
    got_rhs, got_w = policy_system(st, act, succ, p, cost, live, is_goal, V, beta, weights)
    np.testing.assert_allclose(got_rhs, rhs, rtol=1e-14, atol=1e-300)
    if weights:
        np.testing.assert_array_equal(got_w, w)
    else:
        assert got_w.size == 0


def test_expected_over_atoms_is_the_numpy_code():
    succ, _, _, _, _, is_goal, _, st = entropic_rows(5, 5)
    rng = np.random.default_rng(3)
    q = rng.random((st.size, succ.shape[1], succ.shape[2]))
    h = rng.random(succ.shape[0]) * 10
    expected = np.sum(q * np.where(is_goal[succ[st]], 0.0, h[succ[st]]), axis=2)
    np.testing.assert_allclose(expected_over_atoms(st, succ, is_goal, q, h), expected, rtol=1e-14)


def backward_by_csgraph(model, policy, within, seeds):
    """The breadth-first search of scipy's csgraph on the reversed policy graph, from a hub that
    points to every seed (ssprisk before the kernel)."""
    import scipy.sparse.csgraph as csgraph

    S = model.is_goal.size
    st = np.flatnonzero(within)
    succ, live = model.succ[st, policy[st]], model.live[st, policy[st]]
    rows = np.repeat(st, succ.shape[1]).reshape(succ.shape)
    hub = np.flatnonzero(seeds)
    head = np.concatenate([rows[live], hub])
    tail = np.concatenate([succ[live], np.full(hub.size, S)])
    rev = sp.csr_array((np.ones(head.size), (tail, head)), shape=(S + 1, S + 1))
    order = csgraph.breadth_first_order(rev, S, directed=True, return_predecessors=False)
    out = np.zeros(S, bool)
    out[order[order < S]] = True
    return out & within | seeds & within


@pytest.mark.parametrize("seed", range(6))
def test_backward_is_the_csgraph_search(seed):
    succ, _, _, live, _, is_goal, _, _ = entropic_rows(seed, 3)
    rng = np.random.default_rng(seed)
    S = succ.shape[0]
    model = SimpleNamespace(succ=succ, live=live, is_goal=is_goal)
    policy = rng.integers(0, succ.shape[1], S)
    within = ~is_goal & (rng.random(S) < 0.9)
    sizes = []
    for seeds in (is_goal.copy(), rng.random(S) < 0.05, np.zeros(S, bool)):
        got = EntropicModel.backward(model, policy, within, seeds)
        np.testing.assert_array_equal(got, backward_by_csgraph(model, policy, within, seeds))
        sizes.append(int(got.sum()))
    assert sizes[0] > 0 and sizes[2] == 0
