r"""Exact policy evaluation (Theorem 1(iii)), and what every exact solver shares.

*Exact policy evaluation* (:func:`evaluate_policy`). By Proposition 1 and positive
homogeneity, :math:`\sigma_{s}(J) = \max_{q\in\mathcal Q_s} \langle q, J\rangle` and the
maximizer :math:`q_k` (the measure's :meth:`~ssprisk.RiskMeasure.worst_case_kernel` at
:math:`J_k`) makes the linearization exact at that point: :math:`\sigma_s(J_k) = \langle q_k,
J_k \rangle` and :math:`\sigma_s(J) \ge \langle q_k, J\rangle` everywhere. The Newton step
solves the sparse linear system :math:`(I - Q_k) J_{k+1} = c_\mu` on the non-goal states.
Starting from the risk-neutral value (which is below :math:`J_\mu` because :math:`\sigma \ge
\mathbb E`) the iterates increase monotonically to :math:`J_\mu`: :math:`J_{k+1} = c_\mu +
Q_k J_{k+1} \le \mathfrak D_\mu J_{k+1}` gives :math:`J_{k+1} \le J_\mu`, and
:math:`(I-Q_{k+1})J_{k+1} \le c_\mu` gives :math:`J_{k+1} \le J_{k+2}`. The convergence is
finite for polyhedral measures (CVaR) and superlinear for smooth ones (EVaR). With positive
costs and a finite :math:`J_\mu`, every worst-case kernel is transient (its Neumann series
is bounded by :math:`J_\mu`), so a worst-case kernel from which some state cannot reach the
goal proves :math:`J_\mu = +\infty`.

*Shared by the solvers.* :class:`SolveContext` (the SSP restricted to its finite part, the
linear-solve backend, warm starts) and :func:`worst_case_solve`; the certification of an
answer and the public :func:`ssprisk.evaluate_policy` are in :mod:`ssprisk.solvers.certification`.
"""

from __future__ import annotations

import enum
import time
import weakref
from dataclasses import dataclass, field

import numpy as np

from ssprisk.errors import ConvergenceWarning, IllPosedError, warn
from ssprisk.model.mdp import SSP, check_ssp
from ssprisk.operators.bellman import block_edges, policy_rows, policy_step, sup_residual
from ssprisk.operators.graph import edge_reachers, reachers, usable_actions, zero_cost_trap
from ssprisk.operators.linalg import (
    AMG_MIN_UNKNOWNS,
    AbsorbingSolver,
    SingularSystemError,
    edge_symmetry,
    edge_system,
    resolve_linear_solver,
    restricted_system,
)
from ssprisk.risk import RiskMeasure, check_risk
from ssprisk.runtime.progress import IterationProgress
from ssprisk.solvers.solution import Solution
from ssprisk.status import ILL_POSED, MAX_ITER, OPTIMAL, OVERFLOW
from ssprisk.wellposed.certificate import RobustCertificate, finite_certificate

__all__ = [
    "SystemOutcome",
    "SystemSolve",
    "SolveContext",
    "IterationRecord",
    "make_context",
    "worst_case_solve",
    "forcing",
    "evaluate",
    "ill_posed_solution",
]


class SystemOutcome(enum.Enum):
    """How a worst-case linear solve :math:`(I - Q) J = c_\\mu` ended (:func:`worst_case_solve`).

    The solvers branch on these values; the accompanying message is for people only.
    """

    SOLVED = "solved"
    #: some state cannot reach the goal under the kernel: the system has no finite solution
    IMPROPER = "improper"
    #: the factorization or the iterative solve found the system singular
    SINGULAR = "singular"
    #: a solution negative at the scale of its largest entries: singular to working precision
    UNRESOLVED = "unresolved"
    #: the solution is not finite: beyond double precision
    OVERFLOW = "overflow"


@dataclass(frozen=True)
class SystemSolve:
    """The result of :func:`worst_case_solve`: the values (None unless solved), the outcome, why."""

    J: np.ndarray | None
    outcome: SystemOutcome
    message: str = ""


@dataclass
class SolveContext:
    """What every exact solver needs: the SSP restricted to its finite part.

    Attributes
    ----------
    ssp, risk
    finite : ndarray of bool, shape (S,)
        States with a finite value.
    allowed : ndarray of bool, shape (S, A) or None
        Actions that keep the process inside the finite states (None: all).
    cert : RobustCertificate or None
    t0 : float
        ``time.perf_counter()`` at the start of the solve.
    lin : AbsorbingSolver
        The linear-solve backend, with its work counts.
    warm : ndarray of shape (S, A)
        The risk kernel's restart points (NaN: none).
    c_min : float
        The smallest cost of an allowed pair at an unknown state (0 with zero-cost actions).
    meter : IterationProgress
        The bar over the outer iterations (shown on large models, see :mod:`ssprisk.runtime.progress`).
    memo : dict
        What the certificate computes once per context (the free-run depth of
        :func:`ssprisk.solvers.certification.certify`).
    """

    ssp: SSP
    risk: RiskMeasure
    finite: np.ndarray
    allowed: np.ndarray | None
    cert: RobustCertificate | None
    t0: float
    lin: AbsorbingSolver = field(default_factory=AbsorbingSolver)
    warm: np.ndarray | None = None
    meter: IterationProgress = field(default_factory=lambda: IterationProgress("", 0, False))
    memo: dict = field(default_factory=dict, repr=False)
    c_min: float = field(init=False)

    def __post_init__(self):
        if self.warm is None:
            self.warm = np.full((self.ssp.n_states, self.ssp.n_actions), np.nan)
        unk = self.unknown
        ok = np.ones((int(unk.sum()), self.ssp.n_actions), bool) if self.allowed is None else self.allowed[unk]
        costs = self.ssp.step_cost_min[unk][ok]
        self.c_min = float(costs.min()) if costs.size else np.inf

    def target(self, tol: float, TJ: np.ndarray, c: float | None = None) -> float:
        r"""The relative Bellman residual to stop at, for a certified relative error ``tol``.

        :func:`certify` bounds the relative error by about :math:`\|J - \mathfrak D J\|_\infty /
        c_\min`, so the iterations stop at the absolute residual :math:`\mathrm{tol}\, c_\min /
        (2 (1 + \mathrm{tol}))` (half of the budget, the other half is for round-off), returned
        relative to :math:`\max(1, \|\mathfrak D J\|_\infty)` like the recorded residuals. With
        zero costs (``c_min = 0``) it is ``tol`` itself.
        """
        c = self.c_min if c is None else c
        if not c > 0 or not np.isfinite(c):
            return tol
        unk = self.unknown
        scale = max(1.0, float(np.abs(TJ[unk]).max())) if unk.any() else 1.0
        return 0.5 * tol * c / ((1.0 + tol) * scale)

    @property
    def unknown(self) -> np.ndarray:
        """The finite non-goal states, where values are solved for."""
        return self.finite & ~self.ssp.is_goal

    def fill(self, J: np.ndarray) -> np.ndarray:
        """``J`` with ``+inf`` on the infinite states."""
        return np.where(self.finite, J, np.inf)

    def policy_step(self, J: np.ndarray, policy: np.ndarray, *, with_q: bool):
        """:func:`ssprisk.operators.bellman.policy_step` on the finite part, with the warm starts."""
        rows = np.arange(self.ssp.n_states)
        warm = self.warm[rows, policy]
        with np.errstate(over="ignore", invalid="ignore"):  # overflowing values are detected by the callers
            TJ, q = policy_step(self.ssp, self.risk, np.where(self.finite, J, 0.0), policy, with_q=with_q, warm=warm)
        self.warm[rows, policy] = warm
        TJ[np.isnan(TJ)] = np.inf  # inf - inf of an overflow (values and costs are >= 0: no other NaN)
        TJ[~self.finite] = 0.0
        return TJ, q


@dataclass
class IterationRecord:
    """What an inner loop returns: its last iterate and how it ended (``inner``: evaluation
    steps; ``fallbacks``: rejected Newton steps; ``broke_down``: an exact evaluation failed;
    ``ran``: the methods that produced it, in order)."""

    J: np.ndarray | None
    policy: np.ndarray | None
    n_iter: int
    residuals: list
    status: str
    message: str
    inner: int = 0
    fallbacks: int = 0
    broke_down: bool = False
    ran: tuple[str, ...] = ()


def _check_ssp_and_risk(ssp, risk) -> None:
    check_ssp(ssp)
    check_risk(risk)


def _given_certificate(ssp: SSP, risk: RiskMeasure, cert: RobustCertificate) -> RobustCertificate:
    if cert.risk != risk or cert.finite_states.shape != (ssp.n_states,):
        raise ValueError(
            f"certificate was computed for {cert.risk!r} on {cert.finite_states.size} states, "
            f"not for {risk!r} on this SSP ({ssp.n_states} states)"
        )
    return cert


_SYMMETRY: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model_symmetry's, by SSP


def model_symmetry(ssp: SSP) -> float:
    """:func:`~ssprisk.operators.linalg.edge_symmetry` of an SSP's graph (every positive atom),
    computed once per SSP (10^7 edges on a 10^6-cell grid: about a second) for the choice of
    the linear solver."""
    if ssp not in _SYMMETRY:
        pairs, succ, _ = ssp.positive_atoms(probabilities=False)
        _SYMMETRY[ssp] = edge_symmetry(np.floor_divide(pairs, ssp.n_actions), succ, ssp.n_states)
    return _SYMMETRY[ssp]


def make_context(
    ssp: SSP,
    risk: RiskMeasure,
    *,
    check_wellposed: bool,
    on_failure: str,
    linear_solver: str = "auto",
    cert=None,
    progress: bool | None = False,
    name: str = "solve",
) -> SolveContext:
    """Check the arguments, warn about zero-cost traps and certify finiteness.

    ``progress`` and ``name`` set up the bar over the solver's iterations (``ctx.meter``).

    Raises :class:`~ssprisk.IllPosedError` when the certificate proves an infinite value at a
    state the start can reach and ``on_failure="raise"``; otherwise the context is restricted
    to the finite states (infinite values the start cannot reach never make a solve fail).
    """
    _check_ssp_and_risk(ssp, risk)
    t0 = time.perf_counter()
    S = ssp.n_states
    n_unknowns = int((~ssp.is_goal).sum())
    # the graph's symmetry decides AMG against LU, so only look at it when the size allows AMG
    symmetry = None
    if linear_solver == "auto" and n_unknowns >= AMG_MIN_UNKNOWNS:
        symmetry = model_symmetry(ssp)
    lin = AbsorbingSolver(backend=resolve_linear_solver(linear_solver, n_unknowns, symmetry))
    if not check_wellposed:
        finite, allowed, cert = np.ones(S, bool), None, None
    else:
        cert = finite_certificate(ssp, risk) if cert is None else _given_certificate(ssp, risk, cert)
        if not cert.start_finite and on_failure == "raise":
            raise IllPosedError(cert.describe(ssp.start), states=cert.offending_states, certificate=cert)
        finite = cert.finite_states.copy()
        allowed = None if cert.finite else cert.allowed
    if not ssp.available.all():
        allowed = ssp.available if allowed is None else allowed & ssp.available
    # actions no robustly proper policy can use (a "stay" that the adversary keeps in place) never win
    usable = usable_actions(ssp, risk, finite)
    if not usable.all():
        allowed = usable if allowed is None else allowed & usable
    trap = zero_cost_trap(ssp, allowed)
    trap = trap[finite[trap]]
    if trap.size:
        shown = ", ".join(str(int(x)) for x in trap[:10]) + (", ..." if trap.size > 10 else "")
        warn(
            f"states {shown} can avoid the goal forever using zero-cost actions: the Bellman equation has "
            "several solutions there, and ssprisk returns the value of the best robustly proper policy (value "
            "iteration alone would find the smallest solution). Give those actions a positive cost to make the "
            "solution unique.",
            ConvergenceWarning,
        )
    meter = IterationProgress(name, S, progress)
    return SolveContext(ssp, risk, finite, allowed, cert, t0, lin, meter=meter)


def worst_case_solve(
    ctx: SolveContext,
    policy: np.ndarray,
    q: list,
    x0: np.ndarray | None = None,
    rtol: float = 1e-13,
    rhs: np.ndarray | None = None,
) -> SystemSolve:
    r"""Solve :math:`(I - Q) J = c_\mu` on the unknown states; Q puts ``q`` on the policy's successors
    (the blocks of :func:`ssprisk.operators.bellman.policy_rows` with ``q`` as their probabilities, as
    :func:`ssprisk.operators.bellman.policy_step` returns them).

    ``x0`` (shape (S,)) warm-starts an iterative backend, which stops at the relative
    residual ``rtol`` (see :meth:`ssprisk.operators.linalg.AbsorbingSolver.solve`). With
    ``rhs`` (shape (S,)) it solves :math:`(I - Q)\,\delta = \mathrm{rhs}` instead: a
    correction, which may be negative (the iterative refinement of the certificate). Returns the
    values with :attr:`SystemOutcome.SOLVED`, or no values and the outcome that prevented them:
    an improper kernel (some state cannot reach the goal), a singular system, one float64
    cannot resolve, or an overflow.
    """
    ssp = ctx.ssp
    unk = ctx.unknown
    qc = np.zeros(ssp.n_states)  # the expected outcome cost under the linearizing kernel
    for slots, _, qb, tc in q:
        if tc is not None:
            qc[slots] = (qb * tc).sum(axis=1)
    if len(q) == 1 and isinstance(q[0][0], slice):  # every state's rows in one block: the padded fast path
        _, succ, qb, _ = q[0]
        reach = reachers(succ, qb, unk, ssp.is_goal)
        idx, A = restricted_system(succ, qb, unk)
    else:
        tail, head, w = block_edges(q, ssp.n_states)
        reach = edge_reachers(tail, head, unk, ssp.is_goal)
        idx, A = edge_system(tail, head, w, unk)
    bad = unk & ~reach
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        msg = f"the worst-case kernel is improper: {int(bad.sum())} state(s) (e.g. {first}) cannot reach the goal"
        return SystemSolve(None, SystemOutcome.IMPROPER, msg)
    b = ssp.cost[idx, policy[idx]] + qc[idx] if rhs is None else rhs[idx]
    try:
        x = ctx.lin.solve(A, b, x0=None if x0 is None else x0[idx], rtol=rtol)
    except SingularSystemError as exc:  # singular to working precision
        return SystemSolve(None, SystemOutcome.SINGULAR, f"the worst-case linear system is singular ({exc})")
    if not np.all(np.isfinite(x)):
        msg = "overflow: the worst-case linear system's solution exceeds double precision"
        return SystemSolve(None, SystemOutcome.OVERFLOW, msg)
    if rhs is not None:  # a correction: any sign
        J = np.zeros(ssp.n_states)
        J[idx] = x
        return SystemSolve(J, SystemOutcome.SOLVED)
    if x.size and x.min() < -1e-3 * np.abs(x).max():
        # (I - Q)^-1 >= 0 and the costs are >= 0, so the exact solution is >= 0: negative entries
        # at the scale of the largest ones are no round-off but a system float64 cannot resolve
        msg = "the worst-case linear system is singular to working precision (its solution is negative)"
        return SystemSolve(None, SystemOutcome.UNRESOLVED, msg)
    J = np.zeros(ssp.n_states)
    J[idx] = np.maximum(x, 0.0)  # the exact solution is >= 0; clip round-off
    J[~ctx.finite] = 0.0
    return SystemSolve(J, SystemOutcome.SOLVED)


def forcing(res: float, tol: float) -> float:
    """Relative accuracy asked of an iterative linear solve at Bellman residual ``res``.

    An inexact Newton forcing term eta = min(1e-3, res): loose while far from the solution,
    superlinear near it (one step from 1e-5 to 1e-10 instead of two), and never tighter than
    a tenth of the target, so the linear error never limits the final residual.
    """
    return max(0.1 * tol, min(1e-3, res) * res)


def evaluate(
    ctx: SolveContext,
    policy: np.ndarray,
    J0: np.ndarray | None,
    tol: float,
    max_iter: int,
    n_sweeps: int = 50,
    *,
    certified: bool = False,
    stall: bool = False,
) -> IterationRecord:
    """Exact evaluation of a policy by Newton on its worst-case kernels (see the module docstring).

    Stops at the relative residual ``tol``, or (``certified=True``) at the residual that
    certifies a relative error ``tol`` (:meth:`SolveContext.target` with the policy's
    smallest cost). The record's status is ``OPTIMAL``, ``ILL_POSED`` (the policy's value is
    infinite; ``J`` is None), ``OVERFLOW`` (its values are beyond double precision; ``J`` is
    None) or ``MAX_ITER``.

    With ``stall=True`` the iteration also ends, with ``OPTIMAL`` and a message saying so, once
    three steps in a row fail to halve the best residual: at the round-off floor, where a
    target below what float64 resolves would otherwise cost ``max_iter`` linear solves. The
    caller must then certify the iterate (:func:`ssprisk.solvers.certification.certify` bounds its
    error whatever the residual).
    """
    ssp = ctx.ssp
    residuals: list[float] = []
    fallbacks = 0
    if J0 is None:
        first = worst_case_solve(ctx, policy, policy_rows(ssp, policy))
        J, reason = first.J, first.message
        if J is None and first.outcome is not SystemOutcome.IMPROPER:  # a proper chain float64 cannot resolve
            return IterationRecord(
                None, policy, 0, residuals, OVERFLOW, f"the policy's values are beyond double precision ({reason})"
            )
        if J is None:
            return IterationRecord(
                None, policy, 0, residuals, ILL_POSED, "the policy is improper even in expectation: " + reason
            )
    else:
        J = np.where(ctx.finite, J0, 0.0)
    monotone = J0 is None  # Newton from the risk-neutral value increases monotonically to J_mu
    unk = ctx.unknown
    c_mu = float(ssp.step_cost_min[np.flatnonzero(unk), policy[unk]].min()) if unk.any() else np.inf
    flat = 0  # steps in a row that did not halve the best residual
    for it in range(1, max_iter + 1):
        TJ, q = ctx.policy_step(J, policy, with_q=True)
        res = sup_residual(J, TJ, unk)
        flat = flat + 1 if residuals and res > 0.5 * min(residuals) else 0
        residuals.append(res)
        thr = ctx.target(tol, TJ, c_mu) if certified else tol
        if res <= thr:
            msg = f"converged in {it} Newton step(s) ({fallbacks} fallback(s))"
            return IterationRecord(J, policy, it, residuals, OPTIMAL, msg, fallbacks=fallbacks)
        if stall and flat >= 3:
            msg = f"stopped at the round-off floor after {it} Newton step(s) (residual {res:.1e})"
            return IterationRecord(J, policy, it, residuals, OPTIMAL, msg, fallbacks=fallbacks)
        step = worst_case_solve(ctx, policy, q, x0=J, rtol=forcing(res, thr))
        Jn, reason, outcome = step.J, step.message, step.outcome
        if Jn is None:
            costs_pos = bool(np.all(ssp.step_cost_min[np.flatnonzero(unk), policy[unk]] > 0))
            if costs_pos and outcome is SystemOutcome.IMPROPER:
                msg = "the policy's risk value is infinite: " + reason
                return IterationRecord(None, policy, it, residuals, ILL_POSED, msg, fallbacks=fallbacks)
            singular = outcome in (SystemOutcome.SINGULAR, SystemOutcome.UNRESOLVED)
            if outcome is SystemOutcome.OVERFLOW or (costs_pos and singular):
                # a proper kernel whose system is singular to working precision, with positive
                # costs: the values exceed what double precision resolves
                msg = f"the policy's values are beyond double precision ({reason})"
                return IterationRecord(None, policy, it, residuals, OVERFLOW, msg, fallbacks=fallbacks)
            # zero costs or round-off: value-iteration sweeps, then retry
            fallbacks += 1
            for _ in range(n_sweeps):
                J, _ = ctx.policy_step(J, policy, with_q=False)
            continue
        # round-off grows like the horizon (max J / c_min) times eps: only a larger decrease counts
        drop = max(1e-6, 1e3 * np.finfo(float).eps * float(J[unk].max()) / max(ctx.c_min, 1e-300))
        if monotone and np.any(Jn[unk] < J[unk] * (1 - drop) - 1e-9):
            # from the risk-neutral value the exact iterates increase: a decrease means the
            # worst-case systems are singular to working precision (a nearly improper chain)
            msg = (
                f"the worst-case linear systems are singular to working precision after {it} step(s) "
                "(a nearly improper worst-case chain)"
            )
            return IterationRecord(J, policy, it, residuals, MAX_ITER, msg, fallbacks=fallbacks)
        J = Jn
    msg = f"policy evaluation did not reach tol={tol:g} in {max_iter} steps"
    return IterationRecord(J, policy, max_iter, residuals, MAX_ITER, msg, fallbacks=fallbacks)


def ill_posed_solution(
    ssp: SSP, risk: RiskMeasure, J: np.ndarray, policy: np.ndarray, method: str, message: str, t0: float, **fields
) -> Solution:
    """The :class:`~ssprisk.Solution` of a problem with infinite values (status ``"ill_posed"``)."""
    return Solution(
        J=J,
        policy=np.asarray(policy, dtype=np.int64),
        n_iter=int(fields.pop("n_iter", 0)),
        residuals=np.asarray(fields.pop("residuals", ()), dtype=np.float64),
        method=method,
        risk=risk,
        start=ssp.start,
        state_labels=ssp.state_labels,
        action_labels=ssp.action_labels,
        message=message,
        status=ILL_POSED,
        wall_time=time.perf_counter() - t0,
        **fields,
    )
