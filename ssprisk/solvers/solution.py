"""The one result type of every ssprisk solver, and its typed statistics.

In the spirit of scipy's ``OptimizeResult``: the values, the policy, the status (from the
vocabulary of :mod:`ssprisk.status`) and a message travel together, ``converged`` is derived
from the status, and the residual history is kept so that convergence can be plotted without
recomputing it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssprisk.operators.linalg import LinearStats
from ssprisk.risk import RiskMeasure
from ssprisk.status import ILL_POSED, OPTIMAL, is_converged
from ssprisk.wellposed.certificate import RobustCertificate

__all__ = ["Solution", "SolverStats"]


@dataclass(frozen=True)
class SolverStats:
    """What a solver run cost and how it went, field by field (``Solution.stats``).

    Attributes
    ----------
    worst_case_horizon : float
        :math:`\\max_s J(s) / \\min c`, an upper estimate of the expected number of steps of
        the worst-case chain: a huge horizon means a nearly improper worst-case chain, whose
        values are accurate to about ``horizon * 1e-16`` relative.
    linear : LinearStats
        The sparse linear solves (backend, solves, AMG setups, Krylov iterations, fallbacks).
    inner_iterations : int
        Newton steps of the exact policy evaluations (policy iteration).
    fallbacks : int
        Rejected Newton steps replaced by value-iteration sweeps.
    methods : tuple of str
        Every method that ran, in order: ``("newton",)``, or ``("newton", "pi")`` when Newton
        handed over to policy iteration (its ``fallback`` setting), ``("pi", "newton")`` when an
        exact evaluation broke down and Newton finished, and so on.
    switched_to : str or None
        The method a solver first handed over to (``methods[1]``), or None.
    switched_iterations : int
        Iterations of that second method (included in ``Solution.n_iter``).
    error_bound : float
        The certified relative error: :math:`|J(s) - J^*(s)| \\le` ``error_bound`` :math:`\\cdot J(s)`
        at every finite state (``inf`` when none is certified; see
        :func:`ssprisk.solvers.certification.certify`).
    """

    worst_case_horizon: float = 0.0
    linear: LinearStats = field(default_factory=LinearStats)
    inner_iterations: int = 0
    fallbacks: int = 0
    switched_to: str | None = None
    switched_iterations: int = 0
    error_bound: float = float("inf")
    methods: tuple[str, ...] = ()


@dataclass(frozen=True, eq=False)
class Solution:
    """The answer of every ssprisk solver (VI, PI, Newton, policy evaluation, DCP).

    Attributes
    ----------
    J : ndarray of shape (n_states,)
        The value function (``+inf`` where the value is infinite; see :attr:`infinite_states`).
    policy : ndarray of int, shape (n_states,)
        A greedy (optimal) stationary policy, or the evaluated policy.
    n_iter : int
        Outer iterations (VI sweeps, PI improvements, Newton steps, convex-concave steps).
    residuals : ndarray of float
        History of the relative Bellman residual :math:`\\|\\mathfrak D J - J\\|_\\infty /
        \\max(1, \\|J\\|_\\infty)` (for :func:`~ssprisk.evaluate_policy`, of :math:`\\mathfrak D_\\mu`).
    method : str
        ``"vi"``, ``"pi"``, ``"newton"``, ``"evaluate"`` or ``"dcp"``.
    risk : RiskMeasure
    start : int
        The SSP's initial state, for :meth:`value_at`.
    message : str
        A human-readable account of how the solve ended.
    status : str
        One of :data:`ssprisk.status.STATUSES`; ``converged`` is derived from it.
    wall_time : float
        Seconds spent in the solver.
    stats : SolverStats
        Typed statistics of the run.
    certificate : RobustCertificate or None
        The well-posedness certificate the solver used (None when it did not compute one).
    info : dict
        Method-specific extras (the DCP's formulation, bound and program, ...).
    settings : settings object or None
        The settings the solve used (:mod:`ssprisk.solvers.settings`), defaults included.

    Two solutions are equal (``==``) when their values, policies, residual histories,
    iteration counts, methods, measures, start states, statuses and messages are equal; the
    wall time, statistics, certificate, extras and settings do not take part.
    """

    J: np.ndarray = field(repr=False)
    policy: np.ndarray = field(repr=False)
    n_iter: int
    residuals: np.ndarray = field(repr=False)
    method: str
    risk: RiskMeasure
    start: int = 0
    message: str = ""
    status: str = OPTIMAL
    wall_time: float = float("nan")
    stats: SolverStats = field(default_factory=SolverStats, repr=False, compare=False)
    certificate: RobustCertificate | None = field(default=None, repr=False, compare=False)
    info: dict = field(default_factory=dict, repr=False, compare=False)
    settings: object = field(default=None, repr=False, compare=False)

    def __eq__(self, other):
        if not isinstance(other, Solution):
            return NotImplemented
        arrays = all(np.array_equal(a, b, equal_nan=True) for a, b in
                     ((self.J, other.J), (self.policy, other.policy), (self.residuals, other.residuals)))  # fmt: skip
        fields = ("n_iter", "method", "risk", "start", "message", "status")
        return arrays and all(getattr(self, f) == getattr(other, f) for f in fields)

    __hash__ = None  # mutable arrays inside: not hashable

    @property
    def converged(self) -> bool:
        """Whether the method reached its tolerance (derived from ``status``; False if ill posed)."""
        return is_converged(self.status)

    @property
    def ill_posed(self) -> bool:
        """Whether some values are infinite."""
        return self.status == ILL_POSED

    @property
    def infinite_states(self) -> np.ndarray:
        """The states with :math:`J = +\\infty` (int, sorted). With status ``"optimal"`` these are
        states the start cannot reach (the values it can reach are finite and certified)."""
        return np.flatnonzero(np.isposinf(self.J))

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
