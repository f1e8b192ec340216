r"""Risk-averse Bellman operators and exact solvers (the paper's Theorem 1 and Lemma 1).

For a one-step coherent risk measure :math:`\sigma` the operators are

.. math::
    (\mathfrak D_\mu J)(s) = c(s,\mu(s)) + \sigma\big(J, s, T(\cdot\mid s,\mu(s))\big), \qquad
    (\mathfrak D J)(s) = \min_a \big[c(s,a) + \sigma\big(J, s, T(\cdot\mid s,a)\big)\big],

with :math:`J = 0` pinned on the goal. Both are monotone (Lemma 1). Theorem 1 says that value
iteration :math:`J^{k+1} = \mathfrak D J^k` converges to :math:`J^*` from any nonnegative
:math:`J^0`, that :math:`J^*` is the unique fixed point, that :math:`J_\mu = \mathfrak D_\mu
J_\mu` has a unique solution for each stationary policy, and that the greedy policy of
:math:`J^*` is optimal.

The paper stops there, calling the nonlinear equations the obstacle. We solve them exactly:

*Exact policy evaluation* (:func:`evaluate_policy`). By Proposition 1 and positive
homogeneity, :math:`\sigma_{s}(J) = \max_{q\in\mathcal Q_s} \langle q, J\rangle` and the
maximizer :math:`q_k = ` ``risk.worst_case`` at :math:`J_k` makes the linearization exact at
that point: :math:`\sigma_s(J_k) = \langle q_k, J_k \rangle` and :math:`\sigma_s(J) \ge
\langle q_k, J\rangle` everywhere. The Newton step solves the sparse linear system
:math:`(I - Q_k) J_{k+1} = c_\mu` on the non-goal states. Starting from the risk-neutral
value (which is below :math:`J_\mu` because :math:`\sigma \ge \mathbb E`) the iterates
increase monotonically to :math:`J_\mu`: :math:`J_{k+1} = c_\mu + Q_k J_{k+1} \le
\mathfrak D_\mu J_{k+1}` gives :math:`J_{k+1} \le J_\mu`, and :math:`(I-Q_{k+1})J_{k+1} \le
c_\mu` gives :math:`J_{k+1} \le J_{k+2}`. The convergence is finite for polyhedral measures
(CVaR) and superlinear for smooth ones (EVaR). With positive costs and a finite
:math:`J_\mu`, every worst-case kernel is transient (its Neumann series is bounded by
:math:`J_\mu`), so a singular :math:`I - Q_k` proves :math:`J_\mu = +\infty`.

*Policy iteration* (:func:`policy_iteration`): exact evaluation, then greedy improvement,
until the policy is stable. Monotone: :math:`J_{\mu_{k+1}} \le J_{\mu_k}`.

*Semismooth Newton* (:func:`newton`): the greedy policy and the worst-case kernel are both
updated at every step (cf. "Semismooth Newton methods for risk-averse dynamic programming",
arXiv 2501.13612, for the discounted case). A step can meet an improper or singular
worst-case kernel even when :math:`J^*` is finite; such steps are rejected and replaced by
value-iteration sweeps, after which Newton is retried. A failed step is *not* evidence of
ill-posedness: finiteness is decided by :func:`ssprisk.robust_certificate`.

*Divergence is an answer.* Before iterating, every solver asks the robust certificate
whether :math:`J^*` is finite. If not, it raises :class:`~ssprisk.IllPosedError` naming the
states from which no robustly proper policy exists, or, with ``on_failure="return"``,
returns a :class:`Solution` with ``converged=False``, :math:`J = +\infty` on those states
and the exact finite values elsewhere.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from .errors import ConvergenceWarning, IllPosedError, SolverError
from .linalg import AbsorbingSolver, SingularSystemError, resolve_linear_solver
from .mdp import SSP, restricted_system
from .risk import Expectation, RiskMeasure
from .wellposed import RobustCertificate, robust_attractor, robust_certificate

__all__ = [
    "Solution",
    "q_values",
    "bellman_operator",
    "policy_operator",
    "greedy_policy",
    "bellman_residual",
    "value_iteration",
    "evaluate_policy",
    "policy_iteration",
    "newton",
    "solve",
    "brute_force",
    "METHODS",
]

OnFailure = Literal["raise", "return"]


# --------------------------------------------------------------------------- result type
@dataclass(frozen=True)
class Solution:
    """The answer of every ssprisk solver (VI, PI, Newton, policy evaluation, DCP).

    Attributes
    ----------
    J : ndarray of shape (n_states,)
        The value function (``+inf`` where the value is infinite).
    policy : ndarray of int, shape (n_states,)
        A greedy (optimal) stationary policy, or the evaluated policy.
    converged : bool
        Whether the method reached its tolerance (False also for ill-posed problems).
    n_iter : int
        Outer iterations (VI sweeps, PI improvements, Newton steps, convex-concave steps).
    residuals : ndarray of float
        History of the relative Bellman residual :math:`\\|\\mathfrak D J - J\\|_\\infty /
        \\max(1, \\|J\\|_\\infty)` (for :func:`evaluate_policy`, of :math:`\\mathfrak D_\\mu`).
    method : str
        ``"vi"``, ``"pi"``, ``"newton"``, ``"evaluate"`` or ``"dcp"``.
    risk : RiskMeasure
    start : int
        The SSP's initial state, for :meth:`value_at`.
    message : str
        A human-readable account of how the solve ended.
    status : str
        ``"optimal"``, ``"max_iter"``, ``"ill_posed"``, or a solver's own status.
    wall_time : float
        Seconds spent in the solver.
    info : dict
        Method-specific extras (inner iterations, fallbacks, dccp status, ...).
    """

    J: np.ndarray = field(repr=False)
    policy: np.ndarray = field(repr=False)
    converged: bool
    n_iter: int
    residuals: np.ndarray = field(repr=False)
    method: str
    risk: RiskMeasure
    start: int = 0
    message: str = ""
    status: str = "optimal"
    wall_time: float = float("nan")
    info: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def residual(self) -> float:
        """The last relative Bellman residual (``nan`` if none was recorded)."""
        return float(self.residuals[-1]) if len(self.residuals) else float("nan")

    def value_at(self, state: int | None = None) -> float:
        """:math:`J(s)`, by default at the SSP's initial state :math:`s_0`."""
        return float(self.J[self.start if state is None else state])

    def __repr__(self) -> str:
        return (
            f"Solution(method={self.method!r}, risk={self.risk!r}, J[s0]={self.value_at():.10g}, "
            f"converged={self.converged}, n_iter={self.n_iter}, residual={self.residual:.3g}, "
            f"status={self.status!r})"
        )


# --------------------------------------------------------------------------- operators
def _check_J(ssp: SSP, J, name: str = "J", *, nonneg: bool = False) -> np.ndarray:
    J = np.asarray(J, dtype=np.float64)
    if J.shape != (ssp.n_states,):
        raise ValueError(f"{name} must have shape ({ssp.n_states},), got {J.shape}")
    if np.any(np.isnan(J)):
        raise ValueError(f"{name} contains NaN at state {int(np.flatnonzero(np.isnan(J))[0])}")
    if nonneg and np.any(J < 0):
        raise ValueError(f"{name} must be nonnegative; {name}[{int(np.flatnonzero(J < 0)[0])}] < 0")
    return J


def _atoms_first_model(ssp: SSP) -> tuple[np.ndarray, np.ndarray]:
    """(succ, prob) as contiguous (K, S, A) arrays, cached on the (immutable) SSP."""
    cache = getattr(ssp, "_atoms_first_cache", None)
    if cache is None:
        cache = (np.ascontiguousarray(np.moveaxis(ssp.succ, -1, 0)), np.ascontiguousarray(np.moveaxis(ssp.prob, -1, 0)))
        ssp._atoms_first_cache = cache
    return cache


# Screening pays for its bounds only on large problems, where the exact values dominate.
_SCREEN_MIN_PAIRS = 20_000


def _q(
    ssp: SSP,
    risk: RiskMeasure,
    J: np.ndarray,
    allowed: np.ndarray | None = None,
    *,
    screen: bool = False,
    current: np.ndarray | None = None,
    hint: np.ndarray | None = None,
) -> np.ndarray:
    """Q(s, a) = c(s, a) + sigma(J, s, T(.|s,a)), shape (S, A); goal rows 0.

    With ``screen=True`` only the row minima (and every entry within a relative 1e-11 of
    them) are exact: an action whose cheap lower bound (the mean) exceeds an upper bound on
    its row's minimum cannot be the minimizer, and gets its lower bound instead of its exact
    value. The upper bound is the exact value of the ``current`` action (usually the
    minimizer again) or the smallest cheap upper bound of the row. For the greedy step that
    is the same answer at a fraction of the cost.

    ``hint`` (shape (S, A)) holds the risk kernel's warm starts (see ``RiskMeasure._hinted_T``);
    it is read and updated in place.
    """

    succT, probT = _atoms_first_model(ssp)
    vT = J[succT]  # (K, S, A): gathered once, contiguous for the batched kernels

    def value(sel):
        at = (slice(None), *sel) if isinstance(sel, tuple) else (slice(None), sel)
        val, h = risk._hinted_T(vT[at], probT[at], None if hint is None else hint[sel])
        if h is not None and hint is not None:
            hint[sel] = h
        return val

    bounds = risk._bounds_T(vT, probT) if screen and ssp.cost.size >= _SCREEN_MIN_PAIRS else None
    if bounds is None:
        Q = ssp.cost + value(Ellipsis)
    else:
        lo, hi = ssp.cost + bounds[0], ssp.cost + bounds[1]
        if allowed is not None:
            hi = np.where(allowed, hi, np.inf)
        need = np.zeros(lo.shape, dtype=bool)
        cut = hi.min(axis=1)
        if current is not None:
            rows = np.arange(lo.shape[0])
            qcur = ssp.cost[rows, current] + value((rows, current))
            cut = np.minimum(cut, qcur)
            need[rows, current] = True  # computed already; excluded below
        # the margin keeps _greedy's tie rule (relative 1e-12) exact on screened entries
        todo = (lo <= (cut + 1e-11 * np.maximum(1.0, np.abs(cut)))[:, None]) & ~need
        Q = lo
        if current is not None:
            Q[rows, current] = qcur
        Q[todo] = ssp.cost[todo] + value(todo)
    if allowed is not None:
        Q = np.where(allowed, Q, np.inf)
    Q[ssp.is_goal] = 0.0
    return Q


def q_values(ssp: SSP, risk: RiskMeasure, J) -> np.ndarray:
    """State-action values :math:`c(s,a) + \\sigma(J, s, T(\\cdot\\mid s,a))`.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    J : array_like of shape (n_states,)

    Returns
    -------
    ndarray of shape (n_states, n_actions)
        Zero on the goal rows.
    """
    return _q(ssp, risk, _check_J(ssp, J))


def _greedy(Q: np.ndarray, current: np.ndarray | None = None, rtol: float = 1e-12) -> np.ndarray:
    """argmin over actions; keep the current action when it is within rtol of the min.

    Keeping the incumbent on ties stops policy iteration from cycling between equally
    good actions.
    """
    pol = np.argmin(Q, axis=1)
    if current is not None:
        qmin = Q[np.arange(Q.shape[0]), pol]
        qcur = Q[np.arange(Q.shape[0]), current]
        keep = qcur <= qmin + rtol * np.maximum(1.0, np.abs(qmin))
        pol = np.where(keep, current, pol)
    return pol


def greedy_policy(ssp: SSP, risk: RiskMeasure, J) -> np.ndarray:
    """The greedy policy :math:`\\arg\\min_a [c(s,a) + \\sigma(J, s, T(\\cdot\\mid s,a))]` (lowest index on ties)."""
    return _greedy(q_values(ssp, risk, J))


def bellman_operator(ssp: SSP, risk: RiskMeasure, J) -> tuple[np.ndarray, np.ndarray]:
    """Apply :math:`\\mathfrak D` (the paper's Lemma 1).

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    J : array_like of shape (n_states,)

    Returns
    -------
    TJ : ndarray of shape (n_states,)
        :math:`\\mathfrak D J`, zero on the goal.
    policy : ndarray of int, shape (n_states,)
        The greedy policy attaining the minimum (lowest index on ties).

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> TJ, pol = ssprisk.bellman_operator(ssp, ssprisk.Expectation(), np.array([2.0, 0.0]))
    >>> TJ.tolist(), pol.tolist()
    ([2.0, 0.0], [0, 0])
    """
    Q = _q(ssp, risk, _check_J(ssp, J))
    pol = _greedy(Q)
    return Q[np.arange(ssp.n_states), pol], pol


def policy_operator(ssp: SSP, risk: RiskMeasure, J, policy) -> np.ndarray:
    """Apply :math:`\\mathfrak D_\\mu` for a stationary policy ``policy`` of shape (n_states,)."""
    J = _check_J(ssp, J)
    succ, prob = ssp.policy_kernel(policy)
    pol = ssp.check_policy(policy)
    out = ssp.cost[np.arange(ssp.n_states), pol] + risk._value(J[succ], prob)
    out[ssp.is_goal] = 0.0
    return out


def _rel_residual(J: np.ndarray, TJ: np.ndarray, mask: np.ndarray) -> float:
    if not mask.any():
        return 0.0
    d = np.abs(TJ[mask] - J[mask]).max()
    scale = max(1.0, float(np.abs(TJ[mask]).max()))
    return float(d / scale)


def bellman_residual(ssp: SSP, risk: RiskMeasure, J) -> float:
    """Relative Bellman residual over the finite states.

    :math:`\\|\\mathfrak D J - J\\|_\\infty / \\max(1, \\|\\mathfrak D J\\|_\\infty)`.
    """
    J = _check_J(ssp, J)
    mask = np.isfinite(J)
    TJ, _ = bellman_operator(ssp, risk, np.where(mask, J, 0.0))
    return _rel_residual(J, TJ, mask & ~ssp.is_goal)


# --------------------------------------------------------------------------- internals
@dataclass
class _Ctx:
    """What every solver needs: the SSP restricted to its finite part."""

    ssp: SSP
    risk: RiskMeasure
    finite: np.ndarray  # (S,) states with finite J*
    allowed: np.ndarray | None  # (S, A) actions kept inside the finite states, None = all
    cert: RobustCertificate | None
    t0: float
    lin: AbsorbingSolver = field(default_factory=AbsorbingSolver)
    hint: np.ndarray | None = None  # (S, A) warm starts of the risk kernel

    def __post_init__(self):
        if self.hint is None:
            self.hint = np.full((self.ssp.n_states, self.ssp.n_actions), np.nan)

    @property
    def unknown(self) -> np.ndarray:
        return self.finite & ~self.ssp.is_goal

    def fill(self, J: np.ndarray) -> np.ndarray:
        return np.where(self.finite, J, np.inf)


def _make_ctx(
    ssp: SSP, risk: RiskMeasure, *, check_wellposed: bool, on_failure: OnFailure, linear_solver: str = "auto"
) -> _Ctx:
    if not isinstance(ssp, SSP):
        raise TypeError(f"ssp must be an ssprisk.SSP, got {type(ssp).__name__}")
    if not isinstance(risk, RiskMeasure):
        raise TypeError(f"risk must be a ssprisk RiskMeasure (e.g. ssprisk.CVaR(0.3)), got {risk!r}")
    if on_failure not in ("raise", "return"):
        raise ValueError(f"on_failure must be 'raise' or 'return', got {on_failure!r}")
    t0 = time.perf_counter()
    S = ssp.n_states
    lin = AbsorbingSolver(backend=resolve_linear_solver(linear_solver, int((~ssp.is_goal).sum())))
    trap = _zero_cost_trap(ssp)
    if trap.size:
        shown = ", ".join(str(int(x)) for x in trap[:10]) + (", ..." if trap.size > 10 else "")
        warnings.warn(
            f"states {shown} can avoid the goal forever using zero-cost actions: Assumption 1 fails there and "
            "the Bellman equation can have several solutions (value iteration from 0 finds the smallest, policy "
            "iteration the value of the proper policies). Give those actions a positive cost to make it unique.",
            ConvergenceWarning,
            stacklevel=3,
        )
    if not check_wellposed:
        return _Ctx(ssp, risk, np.ones(S, bool), None, None, t0, lin)
    cert = robust_certificate(ssp, risk, bound=False)
    if cert.finite:
        return _Ctx(ssp, risk, np.ones(S, bool), None, cert, t0, lin)
    off = cert.offending_states
    msg = _illposed_message(ssp, risk, cert)
    if not cert.exact:
        warnings.warn(
            msg + " Some of these states have zero costs, so their values may still be finite; "
            "solving on the certified states only.",
            ConvergenceWarning,
            stacklevel=3,
        )
    elif on_failure == "raise":
        raise IllPosedError(msg, states=off, certificate=cert)
    return _Ctx(ssp, risk, cert.finite_states.copy(), cert.allowed, cert, t0, lin)


def _zero_cost_trap(ssp: SSP) -> np.ndarray:
    """Non-goal states from which zero-cost actions can keep the process off the goal forever.

    The greatest set T with: every s in T has an action of cost 0 whose successors all lie
    in T. Empty for the usual SSPs with positive costs (checked first, at no cost).
    """
    zero = (ssp.cost == 0) & ~ssp.is_goal[:, None]
    if not zero.any():
        return np.empty(0, dtype=np.int64)
    T = zero.any(axis=1)
    while True:
        inside = np.all(T[ssp.succ] | (ssp.prob <= 0), axis=-1)  # (S, A): support within T
        new = T & np.any(zero & inside, axis=1)
        if np.array_equal(new, T):
            return np.flatnonzero(T)
        T = new


def _illposed_message(ssp: SSP, risk: RiskMeasure, cert: RobustCertificate) -> str:
    off = cert.offending_states
    shown = ", ".join(str(int(s)) for s in off[:10]) + (", ..." if off.size > 10 else "")
    start = " (including the start state)" if not cert.finite_states[ssp.start] else ""
    return (
        f"the nested {risk.name} values are infinite at {off.size} state(s){start}: {shown}. "
        f"From these states no robustly proper policy exists: under every policy the adversary of "
        f"the {risk.name} risk envelope can keep the process away from the goal with a reweighted "
        f"probability of 1 (for CVaR/EVaR: every action has T(states that reach the goal | s, a) "
        f"<= 1 - eps). The paper's Assumption 1 does not rule this out; see ssprisk.robust_certificate."
    )


def _reachers(succ: np.ndarray, weight: np.ndarray, src: np.ndarray, is_goal: np.ndarray) -> np.ndarray:
    """States (among ``src``) that reach the goal in the graph of positive ``weight``."""
    S, K = succ.shape
    rows = np.repeat(np.arange(S), K)
    keep = (weight.ravel() > 0) & np.repeat(src, K)
    # reverse edges succ -> s, plus a super node S -> every goal
    r = np.concatenate([succ.ravel()[keep], np.full(int(is_goal.sum()), S)])
    c = np.concatenate([rows[keep], np.flatnonzero(is_goal)])
    G = sp.csr_array((np.ones(r.size, dtype=np.int8), (r, c)), shape=(S + 1, S + 1))
    order = csgraph.breadth_first_order(G, S, directed=True, return_predecessors=False)
    out = np.zeros(S + 1, dtype=bool)
    out[order] = True
    return out[:S]


def _linear_solve(
    ctx: _Ctx, policy: np.ndarray, q: np.ndarray, x0: np.ndarray | None = None, rtol: float = 1e-13
) -> tuple[np.ndarray | None, str]:
    """Solve (I - Q) J = c_policy on the unknown states; Q puts ``q`` on the policy's successors.

    ``x0`` (shape (S,)) warm-starts an iterative backend, which stops at the relative
    residual ``rtol`` (see :meth:`ssprisk.linalg.AbsorbingSolver.solve`). Returns (J, "") or
    (None, reason) when the kernel is improper (singular system).
    """
    ssp = ctx.ssp
    S = ssp.n_states
    rows = np.arange(S)
    succ = ssp.succ[rows, policy]
    unk = ctx.unknown
    reach = _reachers(succ, q, unk, ssp.is_goal)
    bad = unk & ~reach
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        return (
            None,
            f"the worst-case kernel is improper: {int(bad.sum())} state(s) (e.g. {first}) cannot reach the goal",
        )
    idx, A = restricted_system(succ, q, unk)
    b = ssp.cost[idx, policy[idx]]
    try:
        x = ctx.lin.solve(A, b, x0=None if x0 is None else x0[idx], rtol=rtol)
    except SingularSystemError as exc:  # singular to working precision
        return None, f"the worst-case linear system is singular ({exc})"
    if not np.all(np.isfinite(x)):
        return None, "the worst-case linear system gave non-finite values (nearly improper kernel)"
    J = np.zeros(S)
    J[idx] = np.maximum(x, 0.0)  # the exact solution is >= 0; clip round-off
    J[~ctx.finite] = 0.0
    return J, ""


def _forcing(res: float, tol: float) -> float:
    """Relative accuracy asked of an iterative linear solve at Bellman residual ``res``.

    An inexact Newton forcing term eta = min(1e-3, res): loose while far from the solution,
    superlinear near it (one step from 1e-5 to 1e-10 instead of two), and never tighter than
    a tenth of the target, so the linear error never limits the final residual.
    """
    return max(0.1 * tol, min(1e-3, res) * res)


def _policy_values(ctx: _Ctx, J: np.ndarray, policy: np.ndarray, *, with_q: bool):
    ssp = ctx.ssp
    rows = np.arange(ssp.n_states)
    succ, prob = ssp.succ[rows, policy], ssp.prob[rows, policy]
    Jw = np.where(ctx.finite, J, 0.0)
    val, q, h = ctx.risk._hinted(Jw[succ], prob, ctx.hint[rows, policy], want_q=with_q)
    if h is not None:
        ctx.hint[rows, policy] = h
    TJ = ssp.cost[rows, policy] + val
    TJ[ssp.is_goal] = 0.0
    TJ[~ctx.finite] = 0.0
    return TJ, q


def _bellman(ctx: _Ctx, J: np.ndarray, current: np.ndarray | None = None):
    Jw = np.where(ctx.finite, J, 0.0)
    Q = _q(ctx.ssp, ctx.risk, Jw, ctx.allowed, screen=True, current=current, hint=ctx.hint)
    Q[~ctx.finite] = 0.0
    pol = _greedy(Q, current)
    return Q[np.arange(Q.shape[0]), pol], pol


def _evaluate(ctx: _Ctx, policy: np.ndarray, J0: np.ndarray | None, tol: float, max_iter: int, n_sweeps: int = 50):
    """Exact evaluation of a policy by Newton on distorted kernels.

    Returns (J, n_iter, residuals, status, message); status is "optimal", "infinite" or
    "max_iter".
    """
    ssp = ctx.ssp
    residuals: list[float] = []
    fallbacks = 0
    if J0 is None:
        rows = np.arange(ssp.n_states)
        J, reason = _linear_solve(ctx, policy, ssp.prob[rows, policy])
        if J is None:
            return None, 0, residuals, "infinite", "the policy is improper even in expectation: " + reason
    else:
        J = np.where(ctx.finite, J0, 0.0)
    unk = ctx.unknown
    for it in range(1, max_iter + 1):
        TJ, q = _policy_values(ctx, J, policy, with_q=True)
        res = _rel_residual(J, TJ, unk)
        residuals.append(res)
        if res <= tol:
            return J, it, residuals, "optimal", f"converged in {it} Newton step(s) ({fallbacks} fallback(s))"
        Jn, reason = _linear_solve(ctx, policy, q, x0=J, rtol=_forcing(res, tol))
        if Jn is None:
            costs_pos = bool(np.all(ssp.cost[np.flatnonzero(unk), policy[unk]] > 0))
            if costs_pos and "improper" in reason:
                return None, it, residuals, "infinite", "the policy's risk value is infinite: " + reason
            # zero costs or round-off: value-iteration sweeps, then retry
            fallbacks += 1
            for _ in range(n_sweeps):
                J, _ = _policy_values(ctx, J, policy, with_q=False)
            continue
        J = Jn
    return J, max_iter, residuals, "max_iter", f"policy evaluation did not reach tol={tol:g} in {max_iter} steps"


def _shortest_path_policy(ssp: SSP, allowed: np.ndarray | None) -> np.ndarray:
    """Greedy policy of the deterministic shortest-path distances (-1 where undefined).

    Each action is relaxed to its most likely successor at cost c(s, a); Dijkstra from the
    goal on the reversed graph (scipy.sparse.csgraph) gives distances d, and each state takes
    the action minimizing the one-step look-ahead c(s, a) + E[d(s')]. On rover-like maps this
    is close to the optimal policy, for a cost of O(S log S).
    """
    S, A = ssp.n_states, ssp.n_actions
    ok = np.ones((S, A), dtype=bool) if allowed is None else allowed.copy()
    ok &= ~ssp.is_goal[:, None]
    main = np.take_along_axis(ssp.succ, ssp.prob.argmax(axis=-1)[..., None], axis=-1)[..., 0]  # (S, A)
    s_idx, a_idx = np.nonzero(ok)
    # zero costs would be dropped as missing edges by csgraph; a tiny weight keeps them
    w = np.maximum(ssp.cost[s_idx, a_idx], 1e-12)
    G = sp.csr_array((w, (main[s_idx, a_idx], s_idx)), shape=(S, S))
    d = csgraph.dijkstra(G, directed=True, indices=np.flatnonzero(ssp.is_goal), min_only=True)
    dw = np.where(np.isfinite(d), d, 0.0)
    look = ssp.cost + np.einsum("sak,sak->sa", ssp.prob, dw[ssp.succ])
    reach = np.isfinite(d)[ssp.succ] | (ssp.prob <= 0)
    look = np.where(ok & np.all(reach, axis=-1), look, np.inf)
    pol = np.argmin(look, axis=1)
    return np.where(np.isfinite(look[np.arange(S), pol]) & np.isfinite(d), pol, -1)


def _default_policy0(ctx: _Ctx) -> np.ndarray:
    """A starting policy: the shortest-path policy (see :func:`_shortest_path_policy`),
    completed by the certificate's robust-attractor policy where it is undefined.

    The shortest-path policy need not be robustly proper; the solvers then restart from
    :func:`_robust_policy0` (proper by construction).
    """
    pol = _shortest_path_policy(ctx.ssp, ctx.allowed)
    # the goal rows are -1 but need no action; only compute the robust policy (a certificate
    # when check_wellposed=False) if some other state is left undefined
    undefined = (pol < 0) & ~ctx.ssp.is_goal
    if undefined.any():
        pol = np.where(undefined, _robust_policy0(ctx), pol)
    return np.maximum(pol, 0)


def _robust_policy0(ctx: _Ctx) -> np.ndarray:
    """The robust attractor's policy: robustly proper on every finite state."""
    cert = ctx.cert if ctx.cert is not None else robust_certificate(ctx.ssp, ctx.risk, bound=False)
    return np.where(cert.policy >= 0, cert.policy, 0)


def _start(ctx: _Ctx, policy0: np.ndarray | None, tol: float, max_iter: int):
    """Evaluate the starting policy; the default one falls back to the robust attractor's
    policy when its value is infinite. Returns (J, policy, inner, status, message)."""
    pol = _default_policy0(ctx) if policy0 is None else policy0
    J, inner, _, status, msg = _evaluate(ctx, pol, None, tol, max_iter)
    if J is None and policy0 is None:
        pol = _robust_policy0(ctx)
        J, n2, _, status, msg = _evaluate(ctx, pol, None, tol, max_iter)
        inner += n2
    return J, pol, inner, status, msg


def _pi_loop(ctx: _Ctx, policy: np.ndarray | None, tol: float, max_iter: int, eval_iter: int = 200):
    """Policy iteration from ``policy`` (None: the default start). Returns (J, policy, n_iter,
    residuals, status, message, inner)."""
    J, policy, inner, status, msg = _start(ctx, policy, tol * 1e-2, eval_iter)
    policy = policy.copy()
    if J is None:
        return None, policy, 0, [], status, msg, inner
    residuals = []
    unk = ctx.unknown
    for it in range(1, max_iter + 1):
        if status != "optimal":  # an evaluation broke down (e.g. values beyond float precision)
            return J, policy, it - 1, residuals, "eval_failed", msg, inner
        TJ, new = _bellman(ctx, J, current=policy)
        res = _rel_residual(J, TJ, unk)
        residuals.append(res)
        if res <= tol or np.array_equal(new, policy):
            status = "optimal" if res <= tol else "stable_policy"
            return J, policy, it, residuals, status, f"policy stable after {it} improvement(s)", inner
        policy = new
        J, n_in, _, status, msg = _evaluate(ctx, policy, J, tol * 1e-2, eval_iter)
        inner += n_in
        if J is None:  # cannot happen for an improvement of a finite policy; be loud
            raise SolverError(f"policy iteration produced a policy with infinite value: {msg}")
    msg = f"policy iteration did not converge in {max_iter} improvements"
    return J, policy, max_iter, residuals, "max_iter", msg, inner


_NONMONOTONE_STEPS = 10


def _newton_loop(ctx: _Ctx, J: np.ndarray, pol: np.ndarray, tol: float, max_iter: int, n_sweeps: int):
    """Safeguarded semismooth Newton from (J, pol). Returns (J, pol, n, residuals, status, msg, fallbacks)."""
    unk = ctx.unknown
    residuals: list[float] = []
    fallbacks = 0
    linear = isinstance(ctx.risk, Expectation)
    TJ, pol = _bellman(ctx, J, current=pol)
    res = _rel_residual(J, TJ, unk)
    best, budget = res, _NONMONOTONE_STEPS
    for it in range(1, max_iter + 1):
        residuals.append(res)
        if res <= tol:
            msg = f"converged in {it - 1} Newton step(s), {fallbacks} fallback(s)"
            return J, pol, it - 1, residuals, "optimal", msg, fallbacks
        _, q = _policy_values(ctx, J, pol, with_q=True)
        rtol = _forcing(res, tol)
        Jn, _reason = _linear_solve(ctx, pol, q, x0=J, rtol=rtol)
        accepted = False
        if Jn is not None:
            TJn, pol_n = _bellman(ctx, Jn, current=pol)
            res_n = _rel_residual(Jn, TJn, unk)
            # For a linear measure the step is a policy-iteration step: J decreases
            # monotonically to J* even when the sup-norm residual does not.
            pi_step = linear and bool(np.all(Jn <= J + 10 * rtol * max(1.0, float(np.abs(J).max()))))
            # Non-monotone acceptance: the sup-norm residual is a poor merit function for
            # semismooth Newton (one state's residual can rise while the rest converges),
            # so a bounded number of steps may raise it, to at most 10x the best so far.
            excursion = res_n >= res and budget > 0 and res_n < 10 * best
            if res_n < res or pi_step or excursion:
                budget -= bool(excursion and not pi_step)
                J, TJ, pol, res, accepted = Jn, TJn, pol_n, res_n, True
                best = min(best, res)
        if not accepted:
            fallbacks += 1
            for _ in range(n_sweeps):
                J = TJ
                TJ, pol = _bellman(ctx, J, current=pol)
            res = _rel_residual(J, TJ, unk)
    return J, pol, max_iter, residuals, "max_iter", f"Newton did not reach tol={tol:g} in {max_iter} steps", fallbacks


def _finish(ctx: _Ctx, J, policy, n_iter, residuals, method, status, message, tol, on_failure, **info) -> Solution:
    converged = status == "optimal" or (status == "stable_policy")
    if residuals and residuals[-1] > max(tol, 1e-6) and status == "stable_policy":
        converged = False
    ill = not bool(ctx.finite.all())
    # J / min cost bounds the expected number of steps under the worst-case kernel: a huge
    # horizon means a nearly improper worst-case chain, and relative accuracy ~ eps * horizon.
    pos = ctx.ssp.cost[ctx.unknown]
    pos = pos[pos > 0]
    Jf = np.asarray(J)[ctx.unknown] if J is not None else np.zeros(0)
    horizon = float(Jf.max() / pos.min()) if Jf.size and pos.size else 0.0
    info["worst_case_horizon"] = horizon
    info["linear"] = ctx.lin.as_dict()
    if horizon > 1e8:
        message += (
            f"; the worst-case chain is nearly improper (about {horizon:.2g} expected steps), so the values "
            f"are only accurate to about {max(horizon * 1e-16, 1e-12):.0e} relative"
        )
    if ill:
        converged = False
        message = _illposed_message(ctx.ssp, ctx.risk, ctx.cert) + " Finite values were solved exactly. " + message
        status = "ill_posed"
    sol = Solution(
        J=ctx.fill(J),
        policy=np.asarray(policy, dtype=np.int64),
        converged=converged,
        n_iter=int(n_iter),
        residuals=np.asarray(residuals, dtype=np.float64),
        method=method,
        risk=ctx.risk,
        start=ctx.ssp.start,
        message=message,
        status=status,
        wall_time=time.perf_counter() - ctx.t0,
        info=info,
    )
    if not converged and not ill:
        if on_failure == "raise" and status not in ("max_iter",):
            raise SolverError(f"{method}: {message}")
        warnings.warn(f"{method}: {message}", ConvergenceWarning, stacklevel=3)
    return sol


def _setup(ssp, risk, policy0, tol, max_iter, check_wellposed, on_failure, linear_solver):
    """Validate the options and certify finiteness (PI and Newton). Returns (ctx, policy0 or None)."""
    _check_options(tol, max_iter)
    ctx = _make_ctx(ssp, risk, check_wellposed=check_wellposed, on_failure=on_failure, linear_solver=linear_solver)
    return ctx, (None if policy0 is None else ssp.check_policy(policy0))


def _check_options(tol: float, max_iter: int) -> None:
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    if int(max_iter) < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter!r}")


# --------------------------------------------------------------------------- public solvers
def value_iteration(
    ssp: SSP,
    risk: RiskMeasure,
    *,
    J0=None,
    tol: float = 1e-8,
    max_iter: int = 100_000,
    gauss_seidel: bool = False,
    check_wellposed: bool = True,
    on_failure: OnFailure = "raise",
) -> Solution:
    """Value iteration :math:`J^{k+1} = \\mathfrak D J^k` (Theorem 1(i)).

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    J0 : array_like of shape (n_states,), optional
        Nonnegative starting point (default 0).
    tol : float, optional
        Stop when the relative sup-norm residual
        :math:`\\|\\mathfrak D J - J\\|_\\infty / \\max(1, \\|\\mathfrak D J\\|_\\infty)` is below it.
    max_iter : int, optional
        Cap on the sweeps; reaching it gives ``converged=False`` and a
        :class:`~ssprisk.ConvergenceWarning`, never a silent answer.
    gauss_seidel : bool, optional
        Update the states block by block in order of their distance to the goal (the
        attractor layers), using the newest values at once. Usually needs far fewer sweeps.
    check_wellposed : bool, optional
        Decide finiteness with :func:`ssprisk.robust_certificate` first (default True).
    on_failure : {"raise", "return"}
        What to do when the values are infinite: raise :class:`~ssprisk.IllPosedError`,
        or return a :class:`Solution` with ``converged=False``.

    Returns
    -------
    Solution
        ``residuals`` holds the residual of every sweep.
    """
    _check_options(tol, max_iter)
    ctx = _make_ctx(ssp, risk, check_wellposed=check_wellposed, on_failure=on_failure)
    J = np.zeros(ssp.n_states) if J0 is None else _check_J(ssp, J0, "J0", nonneg=True).copy()
    J[ssp.is_goal] = 0.0
    J = np.where(ctx.finite, J, 0.0)
    unk = ctx.unknown
    residuals = []
    blocks = None
    if gauss_seidel:
        att = robust_attractor(ssp, Expectation(), mode="some")
        order = np.argsort(np.where(att.layer_of >= 0, att.layer_of, np.iinfo(np.int64).max), kind="stable")
        order = order[unk[order]]
        lo = att.layer_of[order]
        cuts = np.flatnonzero(np.diff(lo)) + 1
        blocks = np.split(order, cuts)
    status, msg = "max_iter", f"value iteration did not reach tol={tol:g} in {max_iter} sweeps"
    policy = np.zeros(ssp.n_states, dtype=np.int64)
    n = max_iter
    for it in range(1, max_iter + 1):
        if blocks is None:
            TJ, policy = _bellman(ctx, J)
            res = _rel_residual(J, TJ, unk)
            J = TJ
        else:
            J_old = J.copy()
            for b in blocks:
                Qb = ssp.cost[b] + risk._value(J[ssp.succ[b]], ssp.prob[b])
                if ctx.allowed is not None:
                    Qb = np.where(ctx.allowed[b], Qb, np.inf)
                J[b] = Qb.min(axis=1)
            res = _rel_residual(J_old, J, unk)
        residuals.append(res)
        if res <= tol:
            status, msg, n = "optimal", f"converged in {it} sweep(s)", it
            break
    _, policy = _bellman(ctx, J)
    return _finish(ctx, J, policy, n, residuals, "vi", status, msg, tol, on_failure)


def evaluate_policy(
    ssp: SSP,
    risk: RiskMeasure,
    policy,
    *,
    J0=None,
    tol: float = 1e-12,
    max_iter: int = 200,
    linear_solver: str = "auto",
    on_failure: OnFailure = "raise",
) -> Solution:
    """Exact evaluation of a stationary policy: the unique solution of :math:`J = \\mathfrak D_\\mu J` (Theorem 1(iii)).

    Solved by the monotone Newton iteration on the worst-case kernels described in the module
    docstring: at :math:`J_k` take :math:`q_k` = ``risk.worst_case`` at every state, then
    solve :math:`(I - Q_k) J = c_\\mu` on the non-goal states. Coherence (positive
    homogeneity) makes this linearization exact at :math:`J_k`.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    policy : array_like of int, shape (n_states,)
    J0 : array_like, optional
        Starting point (default: the policy's risk-neutral value, a lower bound).
    tol : float, optional
        Tolerance on the relative residual of :math:`\\mathfrak D_\\mu`.
    max_iter : int, optional
    linear_solver : {"auto", "direct", "amg"}
        Backend of the sparse linear solves (see :mod:`ssprisk.linalg`): a fresh sparse LU,
        warm-started algebraic multigrid, or ``"auto"`` (LU below
        :data:`ssprisk.linalg.AMG_MIN_UNKNOWNS` unknowns, AMG above).
    on_failure : {"raise", "return"}
        An infinite policy value raises :class:`~ssprisk.IllPosedError`, or returns
        ``J = inf`` with ``converged=False``.
    """
    _check_options(tol, max_iter)
    pol = ssp.check_policy(policy)
    if on_failure not in ("raise", "return"):
        raise ValueError(f"on_failure must be 'raise' or 'return', got {on_failure!r}")
    ctx = _make_ctx(ssp, risk, check_wellposed=False, on_failure=on_failure, linear_solver=linear_solver)
    J0 = None if J0 is None else _check_J(ssp, J0, "J0", nonneg=True)
    J, n, res, status, msg = _evaluate(ctx, pol, J0, tol, max_iter)
    if status == "infinite":
        if on_failure == "raise":
            raise IllPosedError(f"policy evaluation under {risk.name}: {msg}")
        return Solution(
            J=np.where(ssp.is_goal, 0.0, np.inf),
            policy=pol,
            converged=False,
            n_iter=n,
            residuals=np.asarray(res),
            method="evaluate",
            risk=risk,
            start=ssp.start,
            message=msg,
            status="ill_posed",
            wall_time=time.perf_counter() - ctx.t0,
        )
    return _finish(ctx, J, pol, n, res, "evaluate", status, msg, tol, on_failure)


def policy_iteration(
    ssp: SSP,
    risk: RiskMeasure,
    *,
    policy0=None,
    tol: float = 1e-10,
    max_iter: int = 200,
    eval_max_iter: int = 200,
    linear_solver: str = "auto",
    check_wellposed: bool = True,
    on_failure: OnFailure = "raise",
) -> Solution:
    """Policy iteration: exact policy evaluation, then greedy improvement, until the policy is stable.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    policy0 : array_like of int, optional
        A proper starting policy. Default: the greedy policy of the deterministic
        shortest-path distances (Dijkstra on the most likely moves), or, if its risk value
        is infinite, the robust attractor's policy. (Starting from :math:`J = 0` with CVaR
        ties gives singular systems.)
    tol : float, optional
        Tolerance on the relative Bellman residual.
    max_iter : int, optional
        Cap on the improvements.
    eval_max_iter : int, optional
        Cap on the Newton steps of each evaluation.
    linear_solver : {"auto", "direct", "amg"}
        Backend of the sparse linear solves (see :mod:`ssprisk.linalg`): a fresh sparse LU,
        warm-started algebraic multigrid, or ``"auto"`` (LU below
        :data:`ssprisk.linalg.AMG_MIN_UNKNOWNS` unknowns, AMG above).
    check_wellposed, on_failure
        As in :func:`value_iteration`.
    """
    ctx, pol0 = _setup(ssp, risk, policy0, tol, max_iter, check_wellposed, on_failure, linear_solver)
    J, pol, n, res, status, msg, inner = _pi_loop(ctx, pol0, tol, max_iter, eval_max_iter)
    if J is None:
        raise IllPosedError(f"policy iteration: the starting policy has an infinite value: {msg}")
    info = {"inner_iterations": inner}
    if status == "eval_failed":
        # Exact evaluation broke down (a nearly singular worst-case system): finish with the
        # safeguarded Newton iteration from the last iterate, and say so.
        J, pol, n_nt, res_nt, status, msg_nt, fb = _newton_loop(ctx, J, pol, tol, 100, 20)
        info.update(fallback="newton", newton_steps=n_nt, newton_fallbacks=fb)
        n, res = n + n_nt, [*res, *res_nt]
        msg = f"exact policy evaluation failed ({msg}); finished with safeguarded Newton: {msg_nt}"
    return _finish(ctx, J, pol, n, res, "pi", status, msg, tol, on_failure, **info)


def newton(
    ssp: SSP,
    risk: RiskMeasure,
    *,
    policy0=None,
    tol: float = 1e-10,
    max_iter: int = 100,
    n_sweeps: int = 20,
    linear_solver: str = "auto",
    check_wellposed: bool = True,
    on_failure: OnFailure = "raise",
) -> Solution:
    """Semismooth Newton on the Bellman equation :math:`J = \\mathfrak D J`.

    At :math:`J_k`: the greedy policy :math:`\\mu_k` and its worst-case kernel :math:`Q_k`
    give the Newton step :math:`(I - Q_k) J_{k+1} = c_{\\mu_k}`. The step is accepted when the
    kernel is transient and the residual decreases (up to 10 steps may raise it, to at most
    10 times the best residual so far: a non-monotone safeguard, because the sup-norm
    residual is a poor merit function for semismooth Newton); otherwise ``n_sweeps``
    value-iteration sweeps are taken from :math:`J_k` and Newton is retried. For the
    expectation the step is a policy-iteration step and is accepted whenever it lowers
    :math:`J`. It starts from the value of ``policy0`` or, by default, from :math:`J = 0`
    (below :math:`J^*`), where every action ties and the shortest-path policy of
    :func:`policy_iteration` breaks the ties.

    The linear solves may be inexact (``linear_solver="amg"``): each is asked for a relative
    residual of ``max(tol / 10, min(1e-3, r) * r)`` at Bellman residual ``r`` (an inexact
    Newton method with a superlinear forcing term); convergence is always judged on the true
    Bellman residual.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure
    policy0 : array_like of int, optional
        A proper starting policy, evaluated first (default: start from :math:`J = 0`).
    tol : float, optional
        Tolerance on the relative Bellman residual.
    max_iter : int, optional
        Cap on the Newton steps.
    n_sweeps : int, optional
        Value-iteration sweeps taken after a rejected step.
    linear_solver : {"auto", "direct", "amg"}
        Backend of the sparse linear solves (see :mod:`ssprisk.linalg`).
    check_wellposed, on_failure
        As in :func:`value_iteration`.

    Returns
    -------
    Solution
        ``info["fallbacks"]`` counts the rejected steps.
    """
    ctx, pol = _setup(ssp, risk, policy0, tol, max_iter, check_wellposed, on_failure, linear_solver)
    if pol is None:
        # J = 0 is below J*, and at J = 0 every action ties, so the shortest-path policy
        # (kept on ties) picks the first Newton step: no evaluation of a starting policy.
        J, pol = np.zeros(ssp.n_states), _default_policy0(ctx)
    else:
        J, _, _, status, msg = _evaluate(ctx, pol, None, max(tol, 1e-6), 200)
        if J is None:
            raise IllPosedError(f"newton: the starting policy has an infinite value: {msg}")
    J, pol, n, residuals, status, msg, fallbacks = _newton_loop(ctx, J, pol, tol, max_iter, n_sweeps)
    return _finish(ctx, J, pol, n, residuals, "newton", status, msg, tol, on_failure, fallbacks=fallbacks)


METHODS = {"pi": policy_iteration, "vi": value_iteration, "newton": newton}


def solve(ssp: SSP, risk: RiskMeasure, method: str = "newton", **options) -> Solution:
    """Solve the risk-averse SSP :math:`J^* = \\mathfrak D J^*` with the chosen method.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure or str
        A measure, or a spec such as ``"cvar:0.3"`` (see :func:`ssprisk.parse_risk`).
    method : {"newton", "pi", "vi", "dcp"}
        Safeguarded semismooth Newton (default: exact, and the fastest; see
        benchmarks/RESULTS.md), policy iteration (exact, monotone), value iteration, or the
        difference-convex program of the paper's Proposition 3.
    **options
        Keyword options of the chosen solver.

    Returns
    -------
    Solution

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> round(ssprisk.solve(ssp, ssprisk.CVaR(0.7)).value_at(), 10)
    3.5
    """
    from .risk import parse_risk

    risk = parse_risk(risk)
    if method == "dcp":
        from .dcp import solve_dcp

        return solve_dcp(ssp, risk, **options)
    try:
        fn = METHODS[method]
    except KeyError:
        raise ValueError(f"unknown method {method!r}; choose one of {sorted([*METHODS, 'dcp'])}") from None
    return fn(ssp, risk, **options)


def brute_force(ssp: SSP, risk: RiskMeasure, *, max_policies: int = 100_000) -> tuple[np.ndarray, int]:
    """The pointwise best value over *all* stationary policies, by exhaustive enumeration.

    An independent check of Theorem 1(iv) on tiny SSPs: each policy is evaluated exactly
    (policies with an infinite value are skipped), and the pointwise minimum is returned.

    Returns
    -------
    J_best : ndarray of shape (n_states,)
    n_finite : int
        How many policies had a finite value.

    Raises
    ------
    ValueError
        If there are more than ``max_policies`` policies.
    """
    import itertools

    free = np.flatnonzero(~ssp.is_goal)
    count = ssp.n_actions**free.size
    if count > max_policies:
        raise ValueError(f"{count} stationary policies exceed max_policies = {max_policies}")
    best = np.full(ssp.n_states, np.inf)
    n_finite = 0
    pol = np.zeros(ssp.n_states, dtype=np.int64)
    for actions in itertools.product(range(ssp.n_actions), repeat=free.size):
        pol[free] = actions
        sol = evaluate_policy(ssp, risk, pol, on_failure="return")
        if sol.converged:
            n_finite += 1
            best = np.minimum(best, sol.J)
    return best, n_finite
