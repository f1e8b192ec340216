r"""Difference-convex programs for risk-averse SSPs (the paper's Proposition 3, Section V, Appendix).

Proposition 3: :math:`J^*` solves

.. math::
    \sup_J \sum_s J(s) \quad\text{s.t.}\quad J(s) \le c(s,a) + \sigma(J, s, T(\cdot\mid s,a))
    \ \ \forall (s,a), \qquad J(s^g) = 0 .

Because :math:`\sigma` is convex in :math:`J`, each constraint is "affine :math:`\le`
convex", a difference-convex (DC) constraint. The paper solves it with the convex-concave
procedure of DCCP; so do we, with cvxpy + dccp. Two subtleties are handled explicitly.

**1. The Appendix's formulation is a relaxation** (``formulation="paper"``). It writes
:math:`\sigma(J) = \inf_\zeta g(\zeta, J)` (the CVaR threshold, or the EVaR exponent) and
moves the :math:`\inf` into the outer program with one :math:`\zeta` shared by every
constraint ("MN+1 variables"). But :math:`J \le c + \inf_\zeta g(\zeta, J)` must hold for
*every* :math:`\zeta`; as a decision variable of a maximization, :math:`\zeta` only has to
make it hold for *some* :math:`\zeta`. The feasible set grows, so the optimum is an upper
bound on :math:`J^*`, and as written the problem is unbounded: for CVaR,
:math:`g \to +\infty` as :math:`\zeta \to -\infty` when :math:`\varepsilon < 1`; for EVaR
(after the change of variables :math:`\tilde J = \zeta J`) the constraint scales with
:math:`\zeta` and the objective :math:`\sum \tilde J` grows without bound. We implement it
literally and add only what it needs to run: the goal pinned (:math:`J(s^g) = 0`, without
which even the risk-neutral LP is unbounded), box bounds on :math:`J` and on :math:`\zeta`
(see :func:`build_dcp`). Its result is reported next to :math:`J^*` with the gap.

**2. A sound DCP** (``formulation="exact"``, the default) keeps :math:`\sigma` as an exact
convex expression of :math:`J`, with no auxiliary variable on the concave side:

* CVaR: :math:`\sigma(J) = \max_{v \in V} \langle v, J \rangle` over the vertices :math:`V`
  of the envelope polytope :math:`\{0 \le q \le p/\varepsilon, \sum q = 1\}` (each vertex
  is a greedy fill of the atoms in some order). For all pairs at once this is one
  ``cp.max`` of a sparse matrix times :math:`J`: a single vectorized DC constraint block.
* EVaR: :math:`\sigma` is the partial minimization of the perspective of log-sum-exp,
  :math:`\sigma(J) = \min_{r, t \ge 0, u} r + t\ln(1/\varepsilon)` s.t.
  :math:`\sum_k u_k \le t`, :math:`t \log(t p_k / u_k) \le r - J_k`. Two exact ways are
  offered (``evar_backend``):

  - ``"atom"`` (default, cleanest and fast): a :class:`RiskTransition` cvxpy atom for all
    pairs at once, convex and increasing, whose value is our exact batched EVaR and whose
    gradient is the worst-case (tilted) distribution. dccp only ever linearizes the
    concave side, so the atom needs no conic form. The same atom works for CVaR.
  - ``"partial_optimize"``: cvxpy's ``partial_optimize`` of the conic program above (with
    ``rel_entr``), one per pair. Two workarounds make dccp accept it: the partial problem
    reports only :math:`J` as its variables and an empty domain (its inner variables are
    minimized out, so they are not variables of the outer program), and the inner
    constraints are vector-shaped so that cvxpy's Lagrangian gradient applies. Exact, but it
    solves one small conic problem per pair and iteration: use it on small instances.

Linearizing the convex side at :math:`J_k` gives :math:`\langle q_k, J\rangle` with
:math:`q_k` the worst-case distribution (positive homogeneity), so each convex-concave step
is the LP of an SSP with the worst-case kernels at :math:`J_k`. Its optimum
:math:`J_{k+1}` satisfies :math:`J_k \le J_{k+1} \le J^*` (:math:`J_k` is feasible for the
LP, and LP-feasible points are feasible for the DC program), so the iterates increase to
:math:`J^*`, the fixed point.

**Bounds and initialization.** We add :math:`0 \le J \le U`, where :math:`U` is the bound
of :func:`ssprisk.robust_certificate` (valid: every feasible point is below :math:`J^*
\le U`); it keeps the first, slack-penalized subproblem bounded. The starting point is the
risk-neutral value :math:`J^{\mathbb E}`, which is feasible (:math:`\sigma \ge \mathbb E`)
and, unlike :math:`J = 0`, not a point of ties for the worst-case kernel (``init="zero"``
is available). dccp's slack penalty starts at ``tau_ini = 10 * n_states`` so that the slack
does not pay (its default 0.005 makes the first subproblem run to the bounds).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from cvxpy.atoms.atom import Atom
from cvxpy.transforms.partial_optimize import PartialProblem, partial_optimize

from .bellman import Solution, _greedy, _q, _rel_residual
from .errors import IllPosedError, SolverError
from .mdp import SSP
from .risk import CVaR, EVaR, Expectation, RiskMeasure
from .wellposed import robust_certificate

__all__ = ["DCProgram", "RiskTransition", "build_dcp", "solve_dcp", "FORMULATIONS"]

FORMULATIONS = ("exact", "paper")
_MAX_K_VERTICES = 7


@dataclass(frozen=True)
class DCProgram:
    """A built (not yet solved) program of :func:`build_dcp`.

    Attributes
    ----------
    problem : cvxpy.Problem
    J : cvxpy.Variable
        The value function (for ``formulation="paper"`` with EVaR, the scaled
        :math:`\\tilde J = \\zeta J`).
    zeta : cvxpy.Variable or None
        The shared threshold/exponent of the paper's formulation.
    formulation : str
    risk : RiskMeasure
    upper : float
        The upper bound ``U`` put on ``J``.
    is_convex : bool
        True for the risk-neutral LP (solve it with ``problem.solve()``; dccp rejects it).
    """

    problem: cp.Problem
    J: cp.Variable
    zeta: cp.Variable | None
    formulation: str
    risk: RiskMeasure
    upper: float
    is_convex: bool


class _PartialMin(PartialProblem):
    """``partial_optimize`` whose inner variables stay inner (the dccp workaround)."""

    def variables(self):
        return list(self.dont_opt_vars)

    @property
    def domain(self):
        return []


class RiskTransition(Atom):
    """:math:`\\sigma(J, s, T(\\cdot\\mid s,a))` for a batch of pairs, as a convex, increasing cvxpy atom.

    Its value is the risk measure's exact batched kernel and its gradient the worst-case
    distributions, which is all the convex-concave procedure needs: dccp only ever
    linearizes it. It has no conic graph implementation, so it can only appear on the
    concave side of a DC constraint (which is where Proposition 3 puts it).

    Parameters
    ----------
    J : cvxpy expression of shape (S,)
    succ, prob : ndarray of shape (n_pairs, K)
    risk : RiskMeasure
    """

    def __init__(self, J, succ, prob, risk):
        self.succ = np.asarray(succ)
        self.prob = np.asarray(prob, dtype=np.float64)
        self.risk = risk
        super().__init__(J)

    def shape_from_args(self):
        return (self.succ.shape[0],)

    def sign_from_args(self):
        return (False, False)

    def is_atom_convex(self):
        return True

    def is_atom_concave(self):
        return False

    def is_incr(self, idx):
        return True

    def is_decr(self, idx):
        return False

    def get_data(self):
        return [self.succ, self.prob, self.risk]

    def numeric(self, values):
        J = np.asarray(values[0], dtype=np.float64).ravel()
        return self.risk._value(J[self.succ], self.prob)

    def _grad(self, values):
        J = np.asarray(values[0], dtype=np.float64).ravel()
        q = self.risk._worst_case(J[self.succ], self.prob)
        n, K = self.succ.shape
        cols = np.repeat(np.arange(n), K)
        # keep explicit zeros so that the sparsity pattern (hence dccp's cached subproblem) is stable
        G = sp.coo_array((q.ravel(), (self.succ.ravel(), cols)), shape=(J.size, n)).tocsc()
        return [G]

    def name(self):
        return f"{self.risk.name}_transition({self.args[0].name()})"


def _pairs(ssp: SSP) -> tuple[np.ndarray, np.ndarray]:
    s, a = np.nonzero(np.broadcast_to(~ssp.is_goal[:, None], ssp.cost.shape))
    return s, a


def _cvar_vertices(ssp: SSP, eps: float, s_idx: np.ndarray, a_idx: np.ndarray) -> sp.csr_array:
    """Sparse (n_pairs * m, S) matrix of the envelope vertices, m per pair (padded by repeats)."""
    succ, prob = ssp.succ[s_idx, a_idx], ssp.prob[s_idx, a_idx]
    n, K = prob.shape
    if K > _MAX_K_VERTICES:
        raise ValueError(
            f"the exact CVaR DCP enumerates the envelope's vertices; K = {K} successors is too many "
            f"(at most {_MAX_K_VERTICES}). Use ssprisk.solve (policy iteration) instead."
        )
    verts = []
    for perm in itertools.permutations(range(K)):
        ps = prob[:, perm]
        before = np.cumsum(ps, axis=1) - ps
        qs = np.clip(np.minimum(ps, eps - before), 0.0, None) / eps
        q = np.empty_like(qs)
        q[:, perm] = qs
        verts.append(q)
    V = np.stack(verts, axis=1)  # (n, n_perm, K)
    # Drop duplicate vertices (ties between orders), then pad every pair to the same count.
    uniq = [np.unique(np.round(V[i], 14), axis=0) for i in range(n)]
    m = max(u.shape[0] for u in uniq)
    Vp = np.stack([np.concatenate([u, np.repeat(u[-1:], m - u.shape[0], axis=0)]) for u in uniq])
    rows = np.repeat(np.arange(n * m), K)
    cols = np.repeat(succ[:, None, :], m, axis=1).ravel()
    vals = Vp.ravel()
    keep = vals != 0
    return sp.csr_array((vals[keep], (rows[keep], cols[keep])), shape=(n * m, ssp.n_states)), m


def _evar_sigma(J: cp.Variable, succ: np.ndarray, prob: np.ndarray, eps: float, solver: str | None):
    """EVaR_eps of J[succ] under prob, as an exact partial minimization (one pair)."""
    m = prob > 0
    x = J[succ[m]]
    k = int(m.sum())
    if k == 1:
        return x[0] if x.ndim else x
    r, t, u = cp.Variable(), cp.Variable(nonneg=True), cp.Variable(k, nonneg=True)
    inner = [
        cp.reshape(cp.sum(u) - t, (1,), order="C") <= 0,
        cp.rel_entr(t * np.ones(k), cp.multiply(1.0 / prob[m], u)) - (r - x) <= 0,
    ]
    pp = partial_optimize(cp.Problem(cp.Minimize(r + t * np.log(1.0 / eps)), inner), opt_vars=[r, t, u], solver=solver)
    pp.__class__ = _PartialMin
    return pp


def build_dcp(
    ssp: SSP,
    risk: RiskMeasure,
    *,
    formulation: str = "exact",
    upper: float | None = None,
    zeta_bounds: tuple[float, float] | None = None,
    solver: str | None = None,
    evar_backend: str = "atom",
) -> DCProgram:
    """Build the difference-convex program of Proposition 3, vectorized.

    Parameters
    ----------
    ssp : SSP
    risk : Expectation, CVaR or EVaR
    formulation : {"exact", "paper"}
        The sound DCP, or the Appendix's relaxation (see the module docstring).
    upper : float, optional
        Upper bound ``U`` on every ``J(s)``; default: the robust certificate's bound.
    zeta_bounds : (float, float), optional
        Box on the paper formulation's shared ``zeta`` (default ``(-U, U)`` for CVaR,
        ``(1e-3, 1)`` for EVaR, which keeps the scaled values below ``U`` so that the
        log-sum-exp gradients do not underflow). The paper gives none; some box is needed for the
        subproblems to be bounded.
    solver : str, optional
        Conic solver for EVaR's inner problems.
    evar_backend : {"atom", "partial_optimize"}
        How the exact EVaR formulation writes :math:`\\sigma`: as a :class:`RiskTransition`
        atom for all pairs (fast; default), or as one cvxpy ``partial_optimize`` of the
        perspective of log-sum-exp per pair (pure cvxpy conic modelling; slow).

    Returns
    -------
    DCProgram

    Raises
    ------
    IllPosedError
        When the certificate says the values are infinite (no finite bound exists).
    """
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")
    if not isinstance(risk, (Expectation, CVaR, EVaR)):
        raise ValueError(f"the DCPs are built for Expectation, CVaR and EVaR; got {risk!r}")
    if upper is None:
        cert = robust_certificate(ssp, risk)
        if not cert.finite:
            raise IllPosedError(
                f"the {risk.name} values are infinite at states {cert.offending_states[:10].tolist()}; "
                "the DCP has no finite optimum",
                states=cert.offending_states,
                certificate=cert,
            )
        upper = cert.bound
    U = float(upper)
    if not np.isfinite(U) or U < 0:
        raise ValueError(f"upper must be a finite nonnegative bound, got {upper!r}")
    S = ssp.n_states
    s_idx, a_idx = _pairs(ssp)
    c = ssp.cost[s_idx, a_idx]
    goal = ssp.goals
    J = cp.Variable(S, name="J")
    zeta = None
    is_expect = isinstance(risk, Expectation) or risk.eps == 1.0
    if is_expect:
        P = sp.csr_array(
            (
                ssp.prob[s_idx, a_idx].ravel(),
                (np.repeat(np.arange(s_idx.size), ssp.n_successors), ssp.succ[s_idx, a_idx].ravel()),
            ),
            shape=(s_idx.size, S),
        )
        cons = [J[s_idx] <= c + P @ J, J[goal] == 0, J >= 0, J <= U]
        prob = cp.Problem(cp.Maximize(cp.sum(J)), cons)
        return DCProgram(prob, J, None, formulation, risk, U, True)
    eps = risk.eps
    if formulation == "exact":
        if isinstance(risk, CVaR):
            V, m = _cvar_vertices(ssp, eps, s_idx, a_idx)
            sigma = cp.max(cp.reshape(V @ J, (s_idx.size, m), order="C"), axis=1)
        elif evar_backend == "atom":
            sigma = RiskTransition(J, ssp.succ[s_idx, a_idx], ssp.prob[s_idx, a_idx], risk)
        elif evar_backend == "partial_optimize":
            sigma = cp.hstack(
                [_evar_sigma(J, ssp.succ[s, a], ssp.prob[s, a], eps, solver) for s, a in zip(s_idx, a_idx, strict=True)]
            )
        else:
            raise ValueError(f"evar_backend must be 'atom' or 'partial_optimize', got {evar_backend!r}")
        cons = [J[s_idx] <= c + sigma, J[goal] == 0, J >= 0, J <= U]
        prob = cp.Problem(cp.Maximize(cp.sum(J)), cons)
        return DCProgram(prob, J, None, formulation, risk, U, False)
    # The Appendix, literally: one zeta shared by every constraint.
    K = ssp.n_successors
    succ = ssp.succ[s_idx, a_idx]
    pr = ssp.prob[s_idx, a_idx]
    Jn = cp.reshape(J[succ.ravel()], (s_idx.size, K), order="C")
    if isinstance(risk, CVaR):
        lo, hi = zeta_bounds if zeta_bounds is not None else (-U, U)
        # zeta has shape (1,), not (): dccp 1.1.1 mis-shapes the tangent of a scalar variable
        # inside a vector expression, (1, n) instead of (n,), which silently broadcasts.
        zeta = cp.Variable(1, name="zeta")
        zb = zeta @ np.ones((1, s_idx.size))  # zeta broadcast over the pairs, shape (n_pairs,)
        zk = zeta @ np.ones((1, s_idx.size * K))
        g = zb + cp.sum(cp.multiply(pr, cp.pos(Jn - cp.reshape(zk, (s_idx.size, K), order="C"))), axis=1) / eps
        cons = [J[s_idx] <= c + g, J[goal] == 0, J >= 0, J <= U, zeta >= lo, zeta <= hi]
    else:
        lo, hi = zeta_bounds if zeta_bounds is not None else (1e-3, 1.0)
        if not 0 < lo < hi:
            raise ValueError(f"EVaR's zeta must be positive: zeta_bounds = {zeta_bounds}")
        zeta = cp.Variable(1, name="zeta")
        logp = np.log(np.where(pr > 0, pr, 1.0))
        # zero-probability slots must not count: give them -inf mass via a large negative shift
        logp = np.where(pr > 0, logp, -1e3)
        g = cp.log_sum_exp(Jn + logp, axis=1) - np.log(eps)
        zc = zeta @ c[None, :]  # zeta * c, shape (n_pairs,)
        cons = [J[s_idx] <= zc + g, J[goal] == 0, J >= 0, J <= hi * U, zeta >= lo, zeta <= hi]
    prob = cp.Problem(cp.Maximize(cp.sum(J)), cons)
    return DCProgram(prob, J, zeta, formulation, risk, U, False)


def solve_dcp(
    ssp: SSP,
    risk: RiskMeasure,
    *,
    formulation: str = "exact",
    solver: str | None = None,
    init="expectation",
    upper: float | None = None,
    zeta_bounds: tuple[float, float] | None = None,
    evar_backend: str = "atom",
    max_iter: int = 100,
    tau_ini: float | None = None,
    ep: float = 1e-7,
    max_slack: float = 1e-7,
    on_failure: str = "raise",
    **dccp_options,
) -> Solution:
    """Solve Proposition 3's program with cvxpy (risk-neutral LP) or dccp (CVaR, EVaR).

    Parameters
    ----------
    ssp : SSP
    risk : Expectation, CVaR or EVaR
    formulation : {"exact", "paper"}
        See the module docstring. ``"paper"`` is the Appendix's relaxation.
    solver : str, optional
        cvxpy solver of the (sub)problems, e.g. ``"CLARABEL"`` (default) or ``"HIGHS"``
        (LPs only) or ``"SCS"``.
    init : {"expectation", "zero"} or array_like of shape (n_states,)
        Starting point of the convex-concave procedure (both named ones are feasible), or a
        warm start such as a previous solution's ``J``.
    upper, zeta_bounds, evar_backend
        Passed to :func:`build_dcp`.
    max_iter, tau_ini, ep, max_slack, **dccp_options
        dccp settings (``tau_ini`` defaults to ``10 * n_states``); further options go to
        the solver.
    on_failure : {"raise", "return"}
        For infinite values: raise :class:`~ssprisk.IllPosedError`, or return a
        :class:`~ssprisk.Solution` with ``J = inf`` on the offending states (``nan`` on the
        others, which the program does not compute) and ``converged=False``.

    Returns
    -------
    Solution
        ``method="dcp"``; ``status`` is cvxpy/dccp's status; ``n_iter`` counts the
        convex-concave iterations; ``info`` holds the formulation, the bound ``U``, the
        shared ``zeta`` (paper formulation) and the program itself.

    Raises
    ------
    SolverError
        When cvxpy or dccp does not report an optimal solution (for example an unbounded
        first subproblem), with the status and what to try.
    IllPosedError
        When the values are infinite.
    """
    from dccp.problem import DCCP, _suppress_sparse_value_warning
    from dccp.utils import DCCPSettings, NonDCCPError

    if isinstance(init, str):
        if init not in ("expectation", "zero"):
            raise ValueError(f"init must be 'expectation', 'zero' or an array of shape (n_states,), got {init!r}")
    else:  # a warm start, e.g. a previous solution: check it before building the program
        init = np.asarray(init, dtype=np.float64)
        if init.shape != (ssp.n_states,) or not np.all(np.isfinite(init)) or np.any(init < 0):
            raise ValueError(f"init must be a finite nonnegative array of shape ({ssp.n_states},)")
    t0 = time.perf_counter()
    if on_failure not in ("raise", "return"):
        raise ValueError(f"on_failure must be 'raise' or 'return', got {on_failure!r}")
    opts = {"upper": upper, "zeta_bounds": zeta_bounds, "solver": solver, "evar_backend": evar_backend}
    try:
        prog = build_dcp(ssp, risk, formulation=formulation, **opts)
    except IllPosedError as exc:
        if on_failure == "raise":
            raise
        J = np.where(exc.certificate.finite_states, np.nan, np.inf)
        J[ssp.is_goal] = 0.0
        return Solution(
            J=J,
            policy=np.zeros(ssp.n_states, dtype=np.int64),
            converged=False,
            n_iter=0,
            residuals=np.array([]),
            method="dcp",
            risk=risk,
            start=ssp.start,
            message=str(exc) + " (for the finite values use ssprisk.solve)",
            status="ill_posed",
            wall_time=time.perf_counter() - t0,
            info={"formulation": formulation},
        )
    solver = solver or "CLARABEL"
    n_iter = 1
    if prog.is_convex:
        try:
            prog.problem.solve(solver=solver, **dccp_options)
        except cp.error.SolverError as exc:
            raise SolverError(f"the risk-neutral LP failed in {solver}: {exc}") from exc
        status = prog.problem.status
    else:
        if isinstance(init, str) and init == "expectation":
            from .bellman import policy_iteration

            J0 = policy_iteration(ssp, Expectation()).J
        elif isinstance(init, str):
            J0 = np.zeros(ssp.n_states)
        else:
            J0 = init
        if prog.zeta is not None:
            # EVaR: zeta = 1 makes J~ = J; CVaR: a threshold inside the values' range.
            prog.zeta.value = np.array([1.0 if isinstance(risk, EVaR) else float(np.median(J0))])
        prog.J.value = np.minimum(J0, prog.upper if prog.zeta is None else np.inf)
        settings = DCCPSettings(
            max_iter=int(max_iter),
            tau_ini=float(tau_ini) if tau_ini is not None else 10.0 * ssp.n_states,
            ep=float(ep),
            max_slack=float(max_slack),
            **{k: dccp_options.pop(k) for k in list(dccp_options) if k in ("mu", "tau_max", "seed", "max_iter_damp")},
        )
        try:
            # cvxpy's log-sum-exp gradient overflows where the paper's EVaR program runs off to
            # its bounds; that failure is reported below through the status, not as a warning.
            with _suppress_sparse_value_warning(), np.errstate(over="ignore", invalid="ignore"):
                engine = DCCP(prog.problem, settings=settings, solver=solver, **dccp_options)
                engine()
        except NonDCCPError as exc:
            raise SolverError(
                f"dccp failed to linearize the program ({exc}). For the paper's EVaR formulation this "
                "happens when the exponentials of the scaled values underflow, which changes the gradient's "
                "sparsity; a smaller box (upper=..., zeta_bounds=...) can help."
            ) from exc
        except cp.error.SolverError as exc:
            raise SolverError(
                f"a convex subproblem failed in {solver} ({exc}). If the first subproblem is unbounded, "
                "give J an upper bound (upper=...) or a larger tau_ini; or try solver='SCS'."
            ) from exc
        status = prog.problem.status
        n_iter = engine.iter.k
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or prog.J.value is None:
        hint = (
            "the problem is unbounded: add bounds on J (upper=...) or raise tau_ini"
            if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE)
            else "dccp did not converge within max_iter (slack above max_slack or objective still moving); "
            "raise max_iter or loosen ep/max_slack"
        )
        raise SolverError(f"solve_dcp({risk.name}, formulation={formulation!r}): status {status!r}; {hint}")
    Jv = np.asarray(prog.J.value, dtype=np.float64).copy()
    zeta = None if prog.zeta is None else float(np.asarray(prog.zeta.value).ravel()[0])
    if formulation == "paper" and isinstance(risk, EVaR):
        Jv = Jv / zeta  # undo the change of variables J~ = zeta J
    Jv[ssp.is_goal] = 0.0
    Jv = np.maximum(Jv, 0.0)
    Q = _q(ssp, risk, Jv)
    pol = _greedy(Q)
    TJ = Q[np.arange(ssp.n_states), pol]
    res = _rel_residual(Jv, TJ, ~ssp.is_goal)
    at_bound = bool(np.any(Jv[~ssp.is_goal] >= prog.upper * (1 - 1e-6))) if prog.upper > 0 else False
    msg = f"dccp/cvxpy status {status} after {n_iter} iteration(s); Bellman residual {res:.2e}"
    if at_bound:
        msg += "; some J(s) sit at the artificial upper bound U (the program wants to be unbounded)"
    return Solution(
        J=Jv,
        policy=pol.astype(np.int64),
        converged=bool(status == cp.OPTIMAL and res <= 1e-5 and not at_bound),
        n_iter=int(n_iter),
        residuals=np.array([res]),
        method="dcp",
        risk=risk,
        start=ssp.start,
        message=msg,
        status=str(status),
        wall_time=time.perf_counter() - t0,
        info={"formulation": formulation, "upper": prog.upper, "zeta": zeta, "at_bound": at_bound, "program": prog},
    )
