"""The sparse linear solves (ssprisk.operators.linalg) and the fast path of the solvers against plain VI."""

import os

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

import ssprisk
from conftest import rel_err
from ssprisk.operators import bellman as operators
from ssprisk.operators import linalg
from ssprisk.operators.graph import shortest_path_policy
from ssprisk.operators.linalg import (
    AMG_MIN_UNKNOWNS,
    AbsorbingSolver,
    SingularSystemError,
    resolve_linear_solver,
    restricted_system,
)
from ssprisk.rover.grid import RoverGrid


def grid_system(n=40, seed=0, risk=None):
    """(I - Q) x = c for the shortest-path policy of a rover grid, Q its worst case at J = E-value."""
    g = RoverGrid(n, n, seed=seed)
    ssp = g.ssp
    rows = np.arange(ssp.n_states)
    pol = np.maximum(shortest_path_policy(ssp), 0)  # -1 on the goal
    succ, prob = ssp.succ[rows, pol], ssp.prob[rows, pol]
    if risk is None:
        q = prob
    else:
        J = ssprisk.evaluate_policy(ssp, ssprisk.Expectation(), pol).J
        q = risk.worst_case(J[succ], prob)
    idx, A = restricted_system(succ, q, ~ssp.is_goal)
    return A, ssp.cost[idx, pol[idx]]


@pytest.mark.parametrize("risk", [None, ssprisk.CVaR(0.3), ssprisk.EVaR(0.7)], ids=["E", "CVaR", "EVaR"])
def test_amg_matches_direct_to_the_requested_residual(risk):
    A, b = grid_system(risk=risk)
    exact = AbsorbingSolver("direct").solve(A, b)
    for rtol in (1e-4, 1e-12):
        solver = AbsorbingSolver("amg")
        x = solver.solve(A, b, rtol=rtol)
        assert np.abs(b - A @ x).max() <= rtol * max(1.0, np.abs(x).max())
        assert solver.fallbacks == 0 and solver.amg_setups == 1 and solver.krylov_iterations >= 1
        # the error of an M-matrix solve is at most horizon x residual; here far below rtol * 1e3
        assert rel_err(x, exact) <= 1e3 * rtol


def test_amg_warm_start_at_the_solution_costs_nothing():
    A, b = grid_system(n=20)
    exact = AbsorbingSolver("direct").solve(A, b)
    solver = AbsorbingSolver("amg")
    x = solver.solve(A, b, x0=exact, rtol=1e-10)
    assert np.array_equal(x, exact) and solver.amg_setups == 0 and solver.krylov_iterations == 0


def test_amg_falls_back_to_the_direct_solve(monkeypatch):
    A, b = grid_system(n=20)
    monkeypatch.setattr(linalg, "AMG_MAX_ITER", 1)  # one BiCGSTAB iteration cannot reach 1e-14
    solver = AbsorbingSolver("amg")
    x = solver.solve(A, b, rtol=1e-14)
    assert solver.fallbacks == 1
    assert rel_err(x, AbsorbingSolver("direct").solve(A, b)) < 1e-13


@pytest.mark.parametrize("risk", [None, ssprisk.CVaR(0.3)], ids=["E", "CVaR"])
def test_the_v_cycle_is_pyamgs_cycle_and_bicgstab_meets_its_sup_norm_target(risk):
    import pyamg

    A, b = grid_system(risk=risk)
    A = sp.csr_matrix(A)
    ml = pyamg.air_solver(A, **linalg._AIR_OPTIONS)
    cycle = linalg._VCycle(ml)
    r = np.random.default_rng(0).standard_normal(A.shape[0])
    # pyamg's own solve with one cycle from x = 0 (its residual checks change nothing in x)
    assert rel_err(cycle(r), ml.solve(r, x0=np.zeros_like(r), maxiter=1, tol=1e-300)) < 1e-12
    exact = AbsorbingSolver("direct").solve(A, b)
    for M in (cycle, lambda v: v):  # AMG-preconditioned and plain BiCGSTAB
        target = 1e-9 * np.abs(exact).max()
        x, iterations = linalg.bicgstab(A, b, np.zeros_like(b), M, target, 500)
        assert iterations >= 1 and np.abs(b - A @ x).max() <= 1.01 * target  # recurrence ~ true residual
        assert rel_err(x, exact) < 1e-6


def test_bicgstab_reports_a_breakdown_and_keeps_its_initial_guess():
    A = sp.csr_matrix(np.eye(3))
    x0 = np.ones(3)
    # a zero preconditioner: the first direction is zero, so <r_hat, A p> = 0
    x, iterations = linalg.bicgstab(A, np.arange(3.0), x0, lambda v: 0 * v, 1e-12, 10)
    assert x is None and iterations == 1 and np.array_equal(x0, np.ones(3))
    x, iterations = linalg.bicgstab(A, np.ones(3), x0, lambda v: v, 1e-12, 10)  # x0 solves it
    assert np.array_equal(x, x0) and iterations == 0


def test_native_output_is_captured_and_counted(capfd):
    """What compiled code prints (os.write to fd 1, or a buffered C printf) never reaches the terminal."""
    import ctypes

    print("before", flush=True)
    with linalg.native_output_captured() as out:
        os.write(1, b"zero diagonal encountered in Jacobi; ignored.\n")
        ctypes.CDLL(None).printf(b"from C, still buffered\n")
    print("after", flush=True)
    assert capfd.readouterr().out == "before\nafter\n"
    assert out.lines == 2 and "Jacobi" in out.text and "from C" in out.text


def test_amg_prints_nothing_and_reports_what_pyamg_printed(capfd, monkeypatch):
    A, b = grid_system(n=20)

    def noisy_setup(self, Ar):  # pyamg's own kernels print like this when a diagonal is zero
        os.write(1, b"Warning : zero diagonal encountered in Jacobi; ignored.\n" * 3)
        original(self, Ar)

    original = AbsorbingSolver._setup
    monkeypatch.setattr(AbsorbingSolver, "_setup", noisy_setup)
    solver = AbsorbingSolver("amg")
    x = solver.solve(A, b, rtol=1e-12)
    assert capfd.readouterr().out == ""
    assert solver.stats().native_messages == 3 and rel_err(x, AbsorbingSolver("direct").solve(A, b)) < 1e-9


def test_singular_and_trivial_systems():
    # a closed class {0, 1}: I - W is singular
    A = sp.csr_array(np.array([[1.0, -1.0], [-1.0, 1.0]]))
    with pytest.raises(SingularSystemError):
        AbsorbingSolver("direct").solve(A, np.ones(2))
    assert AbsorbingSolver("amg").solve(sp.csr_array((0, 0)), np.zeros(0)).shape == (0,)
    assert AbsorbingSolver("amg").solve(sp.csr_array(np.array([[0.5]])), np.array([1.0])).tolist() == [2.0]


def test_linear_solver_option_is_validated():
    assert resolve_linear_solver("auto", AMG_MIN_UNKNOWNS - 1) == "direct"
    assert resolve_linear_solver("auto", AMG_MIN_UNKNOWNS) == "amg"
    assert resolve_linear_solver("direct", 10**7) == "direct"
    with pytest.raises(ValueError, match="linear_solver must be one of"):
        resolve_linear_solver("lu", 10)
    g = RoverGrid(4, 5, seed=1)
    with pytest.raises(ValueError, match="linear_solver"):
        ssprisk.solve(g.ssp, "e", linear_solver="cholesky")


# --------------------------------------------------------------------------- fast path vs plain VI
@pytest.mark.parametrize(("n", "spec"), [(60, "e"), (60, "cvar:0.3"), (20, "evar:0.7")])
@pytest.mark.parametrize("method", ["newton", "pi"])
def test_fast_path_matches_plain_value_iteration(monkeypatch, n, spec, method):
    """AMG solves, inexact Newton, shortest-path start, screening and warm-started EVaR roots
    (all forced on, whatever the size) give the values of plain value iteration."""
    monkeypatch.setattr(operators, "SCREEN_MIN_PAIRS", 0)
    g = RoverGrid(n, n, seed=3)
    risk = ssprisk.parse_risk(spec)
    fast = ssprisk.solve(g.ssp, risk, method=method, linear_solver="amg")
    assert fast.converged and fast.residual <= 1e-10
    assert fast.stats.linear.backend == "amg" and fast.stats.linear.amg_setups >= 1
    vi = ssprisk.value_iteration(g.ssp, risk, tol=1e-12, gauss_seidel=n > 20)
    assert vi.converged
    assert rel_err(fast.J, vi.J) < 1e-8
    # and the optimal policies agree wherever the actions are not tied
    Q = ssprisk.operators.q_values(g.ssp, risk, fast.J)
    Qs = np.sort(Q, axis=1)
    clear = (Qs[:, 1] - Qs[:, 0]) > 1e-6 * np.maximum(1.0, Qs[:, 0])
    assert np.array_equal(fast.policy[clear], vi.policy[clear])


def test_screened_bellman_step_is_exact_where_it_matters():
    """The screened Q has the exact row minima and the exact argmin of the full Q."""
    g = RoverGrid(50, 50, seed=2)
    risk = ssprisk.EVaR(0.5)
    J = ssprisk.solve(g.ssp, "e").J * 1.1
    full = operators.q_values(g.ssp, risk, J)
    cur = np.random.default_rng(0).integers(0, 4, g.ssp.n_states)
    hint = np.full(full.shape, np.nan)
    for _ in range(2):  # second pass: warm-started roots
        scr = operators.q_values(g.ssp, risk, J, screen=True, current=cur, warm=hint)
        assert np.allclose(scr.min(axis=1), full.min(axis=1), rtol=1e-13, atol=0)
        assert np.array_equal(operators.argmin_keep(scr, cur), operators.argmin_keep(full, cur))
        assert np.all(scr <= full * (1 + 1e-13) + 1e-13)  # screened entries are lower bounds
    assert np.isfinite(hint).mean() > 0.3


def test_structural_symmetry_of_grids_chains_and_protocols():
    from ssprisk.model.examples import chain_ssp
    from ssprisk.operators.linalg import structural_symmetry
    from ssprisk.rover.grid import RoverGrid

    g = RoverGrid(12, 12, seed=3).ssp
    # every move can be undone, except the two into the absorbing goal: of the 4*12*11 ordered
    # neighbour pairs the goal's two outgoing ones are missing, and the two into it unanswered
    assert structural_symmetry(g.succ, g.prob) == pytest.approx(1 - 2 / (4 * 12 * 11 - 2))
    c = chain_ssp(50, 0.7)  # forward or stay: no edge has a reverse
    assert structural_symmetry(c.succ, c.prob) == 0.0
    # two states that swap, a third that only enters them: 2 of 3 edges have a reverse
    succ = np.array([[[1]], [[0]], [[0]]])
    assert structural_symmetry(succ, np.ones(succ.shape)) == pytest.approx(2 / 3)


def test_auto_chooses_lu_on_protocol_like_graphs_and_amg_on_grids():
    from ssprisk.model.examples import chain_ssp
    from ssprisk.operators.linalg import AMG_MIN_SYMMETRY
    from ssprisk.risk import Expectation
    from ssprisk.solvers.evaluation import make_context

    assert resolve_linear_solver("auto", AMG_MIN_UNKNOWNS, symmetry=AMG_MIN_SYMMETRY) == "amg"
    assert resolve_linear_solver("auto", AMG_MIN_UNKNOWNS, symmetry=0.0) == "direct"
    assert resolve_linear_solver("amg", 10, symmetry=0.0) == "amg"  # an explicit choice is kept
    chain = chain_ssp(AMG_MIN_UNKNOWNS + 10, 0.7)  # large, but acyclic-ish like a PRISM protocol
    ctx = make_context(chain, Expectation(), check_wellposed=False, on_failure="return")
    assert ctx.lin.backend == "direct"


def test_restricted_system_of_mostly_padded_rows_equals_the_dense_build():
    """The ragged build (most slots padding) gives the same matrix as the one-pass dense build."""
    rng = np.random.default_rng(0)
    S, K = 50, 12
    succ = rng.integers(0, S, (S, K))
    w = rng.random((S, K)) * (rng.random((S, K)) < 0.2)  # about 80% padding: the ragged path
    w[:, 0] += 0.1
    w /= w.sum(axis=1, keepdims=True) * 1.01
    unknown = np.ones(S, bool)
    unknown[[3, 17]] = False
    idx, A = restricted_system(succ, w, unknown)
    dense = np.eye(S)
    np.add.at(dense, (np.repeat(np.arange(S), K), succ.ravel()), -w.ravel())
    assert np.array_equal(idx, np.flatnonzero(unknown))
    assert np.allclose(A.toarray(), dense[np.ix_(idx, idx)], rtol=0, atol=1e-15)
    _, A_full = restricted_system(succ, w + 1e-3 * (w == 0), unknown)  # no padding: the dense path
    assert A_full.nnz > A.nnz


def test_concurrent_captures_restore_standard_output(capfd):
    """Threads of a sweep capture at once: the shared redirection is undone by the last one."""
    import threading

    barrier = threading.Barrier(4)
    counts = []

    def work(i):
        with linalg.native_output_captured() as out:
            barrier.wait()  # all four captures open at the same time
            os.write(1, f"thread {i}\n".encode())
            barrier.wait()
        counts.append(out.lines)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    os.write(1, b"visible\n")
    assert capfd.readouterr().out == "visible\n"
    assert all(c >= 1 for c in counts) and max(counts) == 4  # each saw its own line, perhaps others'


@pytest.mark.parametrize("seed", range(8))
def test_scc_order_makes_nearly_acyclic_systems_block_triangular(seed):
    """A random "protocol" kernel: mostly forward moves with a few short cycles. In the order
    of ``scc_order`` every entry lies on or below the diagonal blocks, and the direct solve in
    that order (no column ordering) gives the plain LU's solution."""
    rng = np.random.default_rng(seed)
    n = 400
    perm = rng.permutation(n)  # hide the order
    edges = []  # (from, to, probability)
    for i in range(n):
        edges += [(perm[i], perm[j], 0.3) for j in rng.integers(i + 1, n + 3, size=2) if j < n]  # j >= n: the goal
        if i % 50 == 7:  # a short cycle back
            edges.append((perm[i], perm[i - 3], 0.2))
    r, c, w = (np.array(a) for a in zip(*edges, strict=True))
    W = sp.csr_array((w, (r, c)), shape=(n, n))
    A = sp.csr_array(sp.eye_array(n) - W)
    order = linalg.scc_order(A)
    assert order is not None and sorted(order.tolist()) == list(range(n))
    _, lab = csgraph.connected_components(A, directed=True, connection="strong")
    rank = np.empty(n, int)
    rank[order] = np.arange(n)
    r, c = A.nonzero()
    assert np.all((rank[c] <= rank[r]) | (lab[c] == lab[r]))  # dependencies first
    b = rng.uniform(0, 1, n)
    x = AbsorbingSolver("direct").solve(A, b)
    np.testing.assert_allclose(A @ x, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(x, sp.linalg.spsolve(sp.csc_array(A), b), rtol=1e-12)


def test_scc_order_declines_grids():
    ssp = RoverGrid(8, 8, seed=0).ssp
    sol = ssprisk.solve(ssp, "e")
    succ, prob = ssp.policy_kernel(sol.policy, trim=True)
    _, A = restricted_system(succ, prob, ~ssp.is_goal)
    assert linalg.scc_order(A) is None  # one component: the column ordering pays
