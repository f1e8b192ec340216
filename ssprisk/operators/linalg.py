r"""Sparse linear solves for the absorbing-chain systems :math:`(I - W)\,x = b`.

Every exact solver (:mod:`ssprisk.solvers.evaluation`, :mod:`ssprisk.solvers`) reduces to a sequence of systems

.. math::
    (I - W_{UU})\, x = b, \qquad W \ge 0,\ W\mathbf 1 \le \mathbf 1,

on the unknown (non-goal, finite) states :math:`U`, where :math:`W` is a policy's worst-case
kernel. When every state reaches the goal in the graph of :math:`W` (checked before the
solve) :math:`I - W_{UU}` is a nonsingular M-matrix and :math:`x \ge 0` for :math:`b \ge 0`.

Two backends:

* ``"direct"``: a fresh sparse LU (SuperLU through :func:`scipy.sparse.linalg.spsolve`).
  Exact to round-off, and the fastest choice up to about :math:`10^4` unknowns. On nearly
  acyclic graphs (PRISM protocols) the unknowns are first put in topological order of their
  strongly connected components (:func:`scc_order`): the matrix is then block lower
  triangular, and LU in that order fills in only next to the small diagonal blocks, so
  SuperLU skips its column ordering (what Storm's topological solver exploits). On a 2-D grid
  its fill-in grows like :math:`n \log n` and its work like :math:`n^{3/2}`, which rules it
  out at :math:`10^6` unknowns (benchmarks/RESULTS.md).
* ``"amg"``: BiCGSTAB (:func:`bicgstab`) preconditioned by one V-cycle of algebraic multigrid
  with approximate ideal restriction (AIR, Manteuffel et al., SIAM J. Sci. Comput. 2018/2019,
  ``pyamg.air_solver``), warm-started from the current iterate. AIR is designed for
  non-symmetric "upwind" M-matrices such as transport discretizations, and a
  stochastic-shortest-path kernel is exactly that: most probability flows towards the goal.
  The cost is linear in :math:`n`. A fresh hierarchy is built for every system: consecutive
  Newton steps change the "upwind" direction of enough rows that a reused hierarchy costs
  more BiCGSTAB iterations than the setups it saves (benchmarks/HISTORY.md). The V-cycle is
  pyamg's, applied without :meth:`pyamg.multilevel.MultilevelSolver.solve`'s stopping test
  (:class:`_VCycle`). The
  solve stops at a requested *relative* residual in the sup-norm, which the Newton
  iterations tighten as they converge (an inexact Newton method), and the true residual is
  checked afterwards: if AMG does not reach it, the system is solved again with the direct
  backend, and the fallback is counted.

``"auto"`` (the default everywhere) chooses by what the matrix is, not by its size alone:
``"amg"`` for at least :data:`AMG_MIN_UNKNOWNS` unknowns *and* a structurally symmetric-ish
transition graph (:func:`structural_symmetry` at least :data:`AMG_MIN_SYMMETRY`: grid worlds,
where moves go both ways), ``"direct"`` otherwise. Protocol models from PRISM are nearly
acyclic (structural symmetry near 0), and there the sparse LU is faster and exact
(benchmarks/HISTORY.md).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
import threading
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

__all__ = [
    "LINEAR_SOLVERS",
    "AMG_MIN_UNKNOWNS",
    "AMG_MAX_ITER",
    "AbsorbingSolver",
    "bicgstab",
    "LinearStats",
    "SingularSystemError",
    "resolve_linear_solver",
    "restricted_system",
    "edge_symmetry",
    "edge_system",
    "scc_order",
    "structural_symmetry",
    "AMG_MIN_SYMMETRY",
]

#: The accepted values of the ``linear_solver`` option.
LINEAR_SOLVERS = ("auto", "direct", "amg")

#: ``"auto"`` switches from the direct solve to AMG at this many unknowns. Measured on rover
#: grids (full Newton solves): at 10^4 unknowns the two are within 25% of each other, at
#: 2.25*10^4 AMG is 1.2-1.7x faster and at 6.25*10^4 1.4-2.4x (benchmarks/RESULTS.md).
AMG_MIN_UNKNOWNS = 15_000

#: ``"auto"`` uses AMG only on transition graphs at least this structurally symmetric. Rover
#: grids have 1.0, the PRISM protocol models 0.0 (consensus, csma, firewire).
AMG_MIN_SYMMETRY = 0.5

#: Cap on the BiCGSTAB iterations of one AMG solve. AIR-preconditioned BiCGSTAB gains about
#: two digits per iteration on rover grids, so the cap only bites when the hierarchy does not
#: fit the matrix (then the direct solve takes over).
AMG_MAX_ITER = 100


# AIR with degree-1 restriction and stronger strength thresholds than pyamg's defaults: the
# setup is most of a Newton step's linear algebra, since the inexact solves need only a few
# iterations. The restriction's threshold 0.2 keeps about 1.6 entries per row of R on the
# worst-case kernels of CVaR and EVaR (3.4 at 0.1: operator complexity 2.6 against 2.0, a
# setup 1.7x as costly, for about three quarters of the iterations); on E kernels the two
# thresholds give the same R (benchmarks/HISTORY.md).
_AIR_OPTIONS = {
    "strength": ("classical", {"theta": 0.5, "norm": "min"}),
    "restrict": ("air", {"theta": 0.2, "degree": 1}),
}


try:  # the C library, to flush printf's buffers (see native_output_captured)
    _LIBC = ctypes.CDLL(None)
except (OSError, TypeError):  # pragma: no cover - platforms without a process-wide handle (Windows)
    _LIBC = None


class SingularSystemError(ArithmeticError):
    """The absorbing-chain matrix is singular to working precision."""


@dataclass(frozen=True)
class LinearStats:
    """The linear-algebra work of one solver run (``Solution.stats.linear``).

    Attributes
    ----------
    backend : str
        ``"direct"`` or ``"amg"``.
    solves, amg_setups, krylov_iterations, fallbacks : int
        Linear solves, AMG hierarchies built, BiCGSTAB iterations, and AMG solves that missed
        their tolerance and were redone by the direct backend.
    native_messages : int
        Lines that pyamg's compiled code printed during the solves (e.g. "zero diagonal
        encountered in Jacobi; ignored", harmless: every AMG answer's true residual is checked).
        They are captured, counted here and not shown.
    """

    backend: str = "direct"
    solves: int = 0
    amg_setups: int = 0
    krylov_iterations: int = 0
    fallbacks: int = 0
    native_messages: int = 0


def restricted_system(succ: np.ndarray, weight: np.ndarray, unknown: np.ndarray) -> tuple[np.ndarray, sp.csr_array]:
    """The matrix :math:`I - W` on the ``unknown`` states, from padded successor lists.

    ``W[s, s']`` is the total ``weight`` that row ``s`` puts on successor ``s'``; successors
    outside ``unknown`` (the goal, absorbing cells) drop out, as in every absorbing-chain
    system :math:`(I - W_{UU}) x = b`.

    Parameters
    ----------
    succ, weight : ndarray of shape (S, K)
    unknown : ndarray of bool, shape (S,)

    Returns
    -------
    idx : ndarray of int, shape (n,)
        The unknown states, in order.
    A : scipy.sparse.csr_array of shape (n, n)
        Built in one pass (each row is its diagonal plus its K successors, duplicates summed),
        because on 10^6-state grids the generic COO route costs more than the solve's setup.
    """
    S, K = succ.shape
    idx = np.flatnonzero(unknown)
    n = idx.size
    pos = np.full(S, -1)
    pos[idx] = np.arange(n)
    own = np.arange(n)[:, None]
    col = pos[succ[idx]]
    w = weight[idx]
    inside = (col >= 0) & (w != 0)
    if K > 2 and 2 * int(np.count_nonzero(inside)) < inside.size:
        return idx, _ragged_system(col, w, inside)
    # dropped successors become zeros added to the diagonal, so every row has K + 1 entries
    indices = np.concatenate([own, np.where(inside, col, own)], axis=1)
    data = np.concatenate([np.ones((n, 1)), np.where(inside, -w, 0.0)], axis=1)
    indptr = np.arange(0, n * (K + 1) + 1, K + 1)
    A = sp.csr_array((data.ravel(), indices.ravel(), indptr), shape=(n, n))
    A.sum_duplicates()
    return idx, A


def edge_system(tail: np.ndarray, head: np.ndarray, weight: np.ndarray, unknown: np.ndarray):
    """:func:`restricted_system` from flat edges ``tail -> head`` of ``weight`` (ragged kernels,
    :func:`ssprisk.operators.bellman.block_edges`): the same ``(idx, A)``, in time linear in the edges."""
    idx = np.flatnonzero(unknown)
    n = idx.size
    pos = np.full(unknown.size, -1)
    pos[idx] = np.arange(n)
    r, c = pos[tail], pos[head]
    keep = (r >= 0) & (c >= 0) & (weight != 0)
    diag = np.arange(n)
    rows, cols = np.concatenate([diag, r[keep]]), np.concatenate([diag, c[keep]])
    A = sp.csr_array((np.concatenate([np.ones(n), -weight[keep]]), (rows, cols)), shape=(n, n))
    A.sum_duplicates()
    return idx, A


def _ragged_system(col: np.ndarray, w: np.ndarray, inside: np.ndarray) -> sp.csr_array:
    """:func:`restricted_system`'s matrix when most slots are padding (PRISM models): each row is
    its diagonal and its ``inside`` entries only, so the work after the mask is O(transitions)."""
    n = col.shape[0]
    r, c = np.nonzero(inside)
    counts = np.bincount(r, minlength=n)
    indptr = np.concatenate([[0], np.cumsum(counts + 1)])
    indices = np.empty(indptr[-1], dtype=np.int64)
    data = np.empty(indptr[-1])
    indices[indptr[:-1]], data[indptr[:-1]] = np.arange(n), 1.0
    at = np.arange(r.size) + r + 1  # the k-th entry of row r follows r + 1 diagonals
    indices[at], data[at] = col[r, c], -w[r, c]
    A = sp.csr_array((data, indices, indptr), shape=(n, n))
    A.sum_duplicates()
    return A


def structural_symmetry(succ: np.ndarray, weight: np.ndarray) -> float:
    """The fraction of the graph's edges ``s -> s'`` (``s != s'``) whose reverse is an edge too.

    Parameters
    ----------
    succ, weight : ndarray of shape (..., K) with leading axis S
        Padded successor lists (any number of middle axes, e.g. actions); an edge has
        positive weight.

    Returns
    -------
    float in [0, 1]; 1.0 for a graph without edges.

    >>> structural_symmetry(np.array([[1], [0]]), np.ones((2, 1)))  # 0 <-> 1
    1.0
    >>> structural_symmetry(np.array([[1], [1]]), np.ones((2, 1)))  # 0 -> 1 only
    0.0
    """
    S = succ.shape[0]
    rows = np.broadcast_to(np.arange(S).reshape((S,) + (1,) * (succ.ndim - 1)), succ.shape).ravel()
    keep = np.asarray(weight).ravel() > 0
    return edge_symmetry(rows[keep], np.asarray(succ).ravel()[keep], S)


def edge_symmetry(tail: np.ndarray, head: np.ndarray, n: int) -> float:
    """:func:`structural_symmetry` of the graph on ``n`` nodes with edges ``tail[i] -> head[i]``
    (e.g. :meth:`ssprisk.SSP.positive_atoms`)."""
    keep = tail != head
    if not keep.any():
        return 1.0
    adj = sp.csr_array((np.ones(int(keep.sum())), (tail[keep], head[keep])), shape=(n, n))
    adj.sum_duplicates()
    adj.data[:] = 1.0
    return float(adj.multiply(adj.T).nnz / adj.nnz)


def resolve_linear_solver(linear_solver: str, n_unknowns: int, symmetry: float | None = None) -> str:
    """The backend ``"auto"`` stands for, after validating the option.

    ``"amg"`` from :data:`AMG_MIN_UNKNOWNS` unknowns on, unless the transition graph's
    ``symmetry`` (:func:`structural_symmetry`; None: unknown, taken as grid-like) is below
    :data:`AMG_MIN_SYMMETRY`; ``"direct"`` otherwise.
    """
    if linear_solver not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver must be one of {LINEAR_SOLVERS}, got {linear_solver!r}")
    if linear_solver == "auto":
        grid_like = symmetry is None or symmetry >= AMG_MIN_SYMMETRY
        return "amg" if n_unknowns >= AMG_MIN_UNKNOWNS and grid_like else "direct"
    return linear_solver


@dataclass
class CapturedOutput:
    """What :func:`native_output_captured` caught: the text and its number of lines."""

    text: str = ""
    lines: int = 0


@contextlib.contextmanager
def native_output_captured() -> Iterator[CapturedOutput]:
    """Capture what compiled code writes to the process's standard output (file descriptor 1).

    pyamg's C++ kernels print warnings with ``printf`` (22,800 lines of "zero diagonal
    encountered in Jacobi" in one EVaR solve of a PRISM model), which ``contextlib.redirect_stdout``
    cannot catch: the descriptor itself is pointed at a temporary file for the duration, and the
    C library's buffers are flushed into it before it is restored.

    The descriptor belongs to the whole process, so concurrent captures (threads of a sweep)
    share one redirection: the first to enter points descriptor 1 at the file, the last to
    leave restores it. Each capture then reports what was written while it was open, which
    may include other threads' lines.
    """
    out = CapturedOutput()
    with _CAPTURE_LOCK:
        if _CAPTURE["depth"] == 0:
            _flush_all()
            # append mode: writes through descriptor 1 always go to the end, whatever a
            # reader's position in the shared file (the descriptors share one offset)
            _CAPTURE["file"] = tempfile.TemporaryFile(mode="a+b")
            _CAPTURE["saved"] = os.dup(1)
            os.dup2(_CAPTURE["file"].fileno(), 1)
        _CAPTURE["depth"] += 1
        tmp = _CAPTURE["file"]
        start = os.lseek(tmp.fileno(), 0, os.SEEK_END)
    try:
        yield out
    finally:
        with _CAPTURE_LOCK:
            _flush_all()
            end = os.lseek(tmp.fileno(), 0, os.SEEK_END)
            tmp.seek(start)
            out.text = tmp.read(end - start).decode(errors="replace")
            out.lines = out.text.count("\n")
            _CAPTURE["depth"] -= 1
            if _CAPTURE["depth"] == 0:
                os.dup2(_CAPTURE["saved"], 1)
                os.close(_CAPTURE["saved"])
                tmp.close()


_CAPTURE_LOCK = threading.Lock()
_CAPTURE = {"depth": 0, "saved": None, "file": None}


def _flush_all() -> None:
    with contextlib.suppress(AttributeError, OSError, ValueError):
        sys.stdout.flush()
    if _LIBC is not None:
        _LIBC.fflush(None)  # C stdio buffers (printf) of every stream


def scc_order(A) -> np.ndarray | None:
    r"""An order of the unknowns that makes ``A`` block lower triangular with small blocks, or None.

    The strongly connected components of the graph of ``A`` (an entry :math:`A_{ij} \ne 0`
    is an edge :math:`i \to j`), dependencies first: scipy labels the components in the
    order its depth-first search completes them, which is a reverse topological order of
    their condensation, so sorting by label puts every :math:`j` that row :math:`i` depends on
    before :math:`i` or in its block (checked; None if a scipy ever labels otherwise). LU in
    this order fills in only within the columns of a block that a row already touches. None
    when the components are too large for that to pay: when :math:`\sum_C |C|^2` exceeds the
    number of entries of ``A``, e.g. on grid worlds, one component.

    >>> A = sp.csr_array(np.array([[1.0, -0.5, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 1.0]]))
    >>> scc_order(A).tolist()  # state 1 first: 0 and 2 depend on it
    [1, 0, 2]
    """
    import scipy.sparse.csgraph as csgraph  # on first use: import ssprisk stays fast

    _, lab = csgraph.connected_components(A, directed=True, connection="strong")
    sizes = np.bincount(lab)
    if float(np.square(sizes, dtype=np.float64).sum()) > A.nnz:
        return None
    A = sp.csr_array(A)
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    if np.any(lab[A.indices] > lab[rows]):  # an entry above the diagonal blocks
        return None
    return np.argsort(lab, kind="stable")


def _direct(A, b: np.ndarray) -> np.ndarray:
    import scipy.sparse.linalg as spla  # on first use: import ssprisk stays fast

    with warnings.catch_warnings():
        warnings.simplefilter("error", spla.MatrixRankWarning)
        try:
            if A.shape[0] == 1:
                with np.errstate(over="ignore"):  # an overflow is reported by the caller
                    return b / A.toarray()[0]
            order = scc_order(A)
            if order is None:
                return np.atleast_1d(spla.spsolve(sp.csc_array(A), b))
            x = np.empty_like(b, dtype=np.float64)
            x[order] = spla.spsolve(sp.csc_array(A[order][:, order]), b[order], permc_spec="NATURAL")
            return x
        except (spla.MatrixRankWarning, RuntimeError) as exc:
            raise SingularSystemError(str(exc)) from exc


@dataclass
class AbsorbingSolver:
    """Solves the sequence of absorbing-chain systems of one solver run, and counts the work.

    Parameters
    ----------
    backend : {"direct", "amg"}
        As resolved by :func:`resolve_linear_solver`.

    Attributes
    ----------
    solves, amg_setups, krylov_iterations, fallbacks : int
        Linear solves, AMG hierarchies built, BiCGSTAB iterations, and AMG solves that missed
        their tolerance and were redone by the direct backend. :meth:`stats` reports them in
        ``Solution.stats.linear``.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> A = sp.csc_array(np.array([[1.0, -0.5], [0.0, 1.0]]))
    >>> AbsorbingSolver("direct").solve(A, np.array([1.0, 1.0])).tolist()
    [1.5, 1.0]
    """

    backend: str = "direct"
    solves: int = 0
    amg_setups: int = 0
    krylov_iterations: int = 0
    fallbacks: int = 0
    native_messages: int = 0
    _ml: object = field(default=None, repr=False)

    def stats(self) -> LinearStats:
        """A frozen snapshot of the counts."""
        return LinearStats(
            self.backend, self.solves, self.amg_setups, self.krylov_iterations, self.fallbacks, self.native_messages
        )

    def solve(self, A, b: np.ndarray, *, x0: np.ndarray | None = None, rtol: float = 1e-13) -> np.ndarray:
        r"""Solve :math:`A x = b` for an absorbing-chain matrix :math:`A = I - W_{UU}`.

        Parameters
        ----------
        A : scipy.sparse array of shape (n, n)
            A nonsingular M-matrix (the caller checks that every unknown reaches the goal).
        b : ndarray of shape (n,)
        x0 : ndarray of shape (n,), optional
            Warm start for AMG (ignored by the direct solve).
        rtol : float, optional
            AMG stops when :math:`\|b - A x\|_\infty \le \mathrm{rtol}\cdot\max(1,
            \|x\|_\infty)` (the relative scale of the Bellman residual); if it cannot, the
            direct solve takes over. Ignored by the direct solve, which is exact to round-off.

        Returns
        -------
        ndarray of shape (n,)

        Raises
        ------
        SingularSystemError
            If the direct solve finds the matrix singular.
        """
        self.solves += 1
        n = A.shape[0]
        if n == 0:
            return np.zeros(0)
        if self.backend == "direct" or n < 2:
            return _direct(A, b)
        Ar = sp.csr_matrix(A)  # pyamg wants the matrix (not array) interface
        x = np.zeros(n) if x0 is None else np.array(x0, dtype=np.float64)
        if self._converged(Ar, b, x, rtol):
            return x
        with native_output_captured() as captured:
            y = self._amg(Ar, b, x, rtol)
        self.native_messages += captured.lines
        if y is not None:
            return y
        self.fallbacks += 1
        return _direct(A, b)

    def _amg(self, Ar, b, x, rtol) -> np.ndarray | None:
        self._setup(Ar)
        # The target is relative to max(1, |x|, |b|); x0 = None gives no scale, so a second
        # pass continues from the first answer with the scale of the solution.
        for _ in range(2):
            target = rtol * max(1.0, float(np.abs(x).max()), float(np.abs(b).max()))
            y = self._bicgstab(Ar, b, x, target)
            if y is None:
                return None
            if self._converged(Ar, b, y, rtol):
                return y
            x = y
        return None

    @staticmethod
    def _converged(Ar, b, x, rtol) -> bool:
        return bool(np.abs(b - Ar @ x).max() <= rtol * max(1.0, float(np.abs(x).max())))

    def _setup(self, Ar) -> None:
        import pyamg

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pyamg's notes on coarse-grid conditioning
            self._ml = _VCycle(pyamg.air_solver(Ar, **_AIR_OPTIONS))
        self.amg_setups += 1

    def _bicgstab(self, Ar, b, x, target) -> np.ndarray | None:
        y, iterations = bicgstab(Ar, b, x, self._ml, target, AMG_MAX_ITER)
        self.krylov_iterations += iterations
        return y


class _VCycle:
    r"""One V-cycle of a pyamg hierarchy from a zero initial guess: the linear operator
    :math:`b \mapsto M^{-1} b` that preconditions BiCGSTAB.

    The cycle of :meth:`pyamg.multilevel.MultilevelSolver.solve` with ``maxiter=1``, without
    its stopping test (a residual and its norm before and after the cycle: two fine-level
    products and three reductions per application) and without the products with the zero
    initial guesses: AIR smooths after the coarse-grid correction only (``presmoother=None``,
    :data:`_AIR_OPTIONS`), so on every level the residual of the zero guess is the right-hand
    side itself. The levels' operators, transfers and smoothers are pyamg's, unchanged.
    """

    def __init__(self, ml):
        self.levels = ml.levels
        self.coarse_solver = ml.coarse_solver

    def __call__(self, b: np.ndarray) -> np.ndarray:
        if len(self.levels) == 1:
            return np.asarray(self.coarse_solver(self.levels[0].A, b), dtype=np.float64).ravel()
        return self._cycle(0, b)

    def _cycle(self, lvl: int, b: np.ndarray) -> np.ndarray:
        level = self.levels[lvl]
        coarse_b = level.R @ b  # the residual of x = 0 is b
        if lvl == len(self.levels) - 2:
            coarse_x = np.ravel(self.coarse_solver(self.levels[-1].A, coarse_b))
        else:
            coarse_x = self._cycle(lvl + 1, coarse_b)
        x = level.P @ coarse_x
        level.postsmoother(level.A, x, b)
        return x


def _dot(x: np.ndarray, y: np.ndarray) -> float:
    # einsum's own loop, not a threaded BLAS call: on a shared machine a threaded level-1 BLAS
    # call waits for a second core, which a memory-bound product of vectors does not need
    return float(np.einsum("i,i->", x, y))


def bicgstab(A, b: np.ndarray, x0: np.ndarray, M, target: float, maxiter: int) -> tuple[np.ndarray | None, int]:
    r"""Right-preconditioned BiCGSTAB (van der Vorst 1992) until :math:`\|b - A x\|_\infty \le` ``target``.

    Parameters
    ----------
    A : sparse matrix of shape (n, n)
    b, x0 : ndarray of shape (n,)
        The right-hand side and the initial guess (not modified).
    M : callable
        The preconditioner :math:`r \mapsto M^{-1} r` (e.g. one AMG V-cycle).
    target : float
        The stopping test, on the recurrence's residual in the sup-norm, the norm of the
        caller's criterion (:meth:`AbsorbingSolver.solve`, which checks the true residual
        afterwards).
    maxiter : int

    Returns
    -------
    x : ndarray of shape (n,) or None
        The last iterate (after ``maxiter`` iterations it may miss ``target``: the caller
        checks), or None on a breakdown (a zero inner product or a non-finite iterate).
    iterations : int
        Iterations taken (one that stops at its half step counts as one).

    Examples
    --------
    >>> A = sp.csr_matrix(np.array([[1.0, -0.5], [0.0, 1.0]]))
    >>> x, it = bicgstab(A, np.array([1.0, 1.0]), np.zeros(2), lambda r: r, 1e-12, 10)
    >>> np.round(x, 12).tolist()
    [1.5, 1.0]
    """
    x = np.array(x0, dtype=np.float64)
    r = b - A @ x
    if np.abs(r).max() <= target:
        return x, 0
    r_hat = r.copy()
    rho = alpha = omega = 1.0
    p = np.zeros_like(x)
    v = np.zeros_like(x)
    for it in range(1, maxiter + 1):
        rho_new = _dot(r_hat, r)
        if rho_new == 0.0 or omega == 0.0:
            return None, it - 1
        beta = (rho_new / rho) * (alpha / omega)
        p = r + beta * (p - omega * v)
        p_hat = M(p)
        v = A @ p_hat
        rv = _dot(r_hat, v)
        if rv == 0.0:
            return None, it
        alpha = rho_new / rv
        s = r - alpha * v
        if np.abs(s).max() <= target:
            x += alpha * p_hat
            return (x if np.all(np.isfinite(x)) else None), it
        s_hat = M(s)
        t = A @ s_hat
        tt = _dot(t, t)
        omega = _dot(t, s) / tt if tt > 0.0 else 0.0
        x += alpha * p_hat + omega * s_hat
        r = s - omega * t
        if not np.all(np.isfinite(x)):
            return None, it
        if np.abs(r).max() <= target:
            return x, it
        rho = rho_new
    return x, maxiter
