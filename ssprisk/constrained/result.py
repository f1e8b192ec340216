r"""The answer of constrained planning (:class:`ConstrainedSolution`), its statistics and settings.

A :class:`ConstrainedSolution` follows the result protocol of every ssprisk answer
(:class:`ssprisk.solvers.solution.Result`): ``J``, ``value``, ``value_at``, ``policy``,
``status``, ``error_bound``, ``risk`` (the objective's measure), ``stats``, ``settings``,
``wall_time``, ``converged``, ``ill_posed``, ``message``. What is specific to constrained
planning has a plain name: ``constraints`` (each bound with the value the returned policy attains,
exactly evaluated), ``dual_bound`` (the certified lower bound on the optimum, by weak duality),
``multipliers`` and ``outcomes`` (the policy's exact outcome probabilities from the start).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ssprisk.risk import RiskMeasure
from ssprisk.solvers.settings import Buildable, check_count, check_on_failure, check_positive
from ssprisk.solvers.solution import Result

__all__ = ["ConstrainedSolution", "ConstrainedStats", "ConstrainedSettings", "ConstraintValue", "Candidate", "METHODS"]

#: The methods of :func:`ssprisk.solve_constrained`.
METHODS = ("auto", "lagrangian", "lp")


@dataclass(frozen=True, kw_only=True)
class ConstrainedSettings(Buildable):
    """Options of :func:`ssprisk.solve_constrained` and :func:`ssprisk.pareto`.

    ``tol``: the certified accuracy of status ``"optimal"``: every constraint holds within ``tol``
    (absolute for a probability, relative to ``max(1, |bound|)`` for an expectation) and the
    objective is within ``tol`` of the dual bound, relative to ``max(|value|, c+)``. ``method``:
    ``"lagrangian"`` (one linear constraint: exact breakpoints of the dual, fast), ``"lp"`` (the
    occupation-measure LP by HiGHS, any number of constraints), or ``"auto"`` (the first for one
    constraint on a model with more than :data:`~ssprisk.constrained.methods.LP_MAX_PAIRS`
    available pairs, the second otherwise). ``cost_scale`` and ``max_levels``: the cost grid of the
    budget-augmented model of VaR/CVaR (see :func:`ssprisk.solve_static`).
    """

    tol: float = 1e-8
    method: str = "auto"
    on_failure: Literal["raise", "return"] = "raise"
    cost_scale: float | None = None
    max_levels: int = 20_000

    def __post_init__(self):
        check_positive("tol", self.tol)
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        check_on_failure(self.on_failure)
        if self.cost_scale is not None:
            check_positive("cost_scale", self.cost_scale)
        check_count("max_levels", self.max_levels)


@dataclass(frozen=True)
class ConstraintValue:
    """One constraint of the answer: its ``spec`` and ``bound``, the ``value`` the returned policy
    attains (exactly evaluated), its certified absolute ``error``, whether it is ``active`` (at its
    bound, within ``tol``) and whether it ``holds``: the certified upper end of the value (``value
    + error``; for a VaR/CVaR row, whose ``value`` is already its upper end, ``value``) within the
    bound's slack (:func:`ssprisk.constrained.functionals.constraint_slack`), the rule status
    ``"optimal"`` asks of every row. For an infeasible problem, ``least`` is the smallest value a
    policy was found to attain (exactly evaluated) and ``least_lower`` a certified lower bound on
    the smallest value any policy attains (``least_lower > bound``: infeasibility proved), else NaN."""

    spec: str
    bound: float
    value: float
    error: float
    active: bool
    least: float = float("nan")
    least_lower: float = float("nan")
    holds: bool = field(kw_only=True)  # no default: every row states it (an infeasible problem's: False)


@dataclass(frozen=True)
class ConstrainedStats:
    """How a constrained solve went (``ConstrainedSolution.stats``).

    Attributes
    ----------
    error_bound : float
        The certified relative gap between the returned policy's objective and the dual bound
        (``inf``: none).
    solves : int
        SSP solves (the Lagrangian's breakpoint search) or 1 (the LP).
    evaluations : int
        Exact policy evaluations.
    vertices : int
        Vertices of the dual envelope found (the Lagrangian).
    randomized_states : tuple of int
        The states of the model where the returned policy randomizes (a budget-dependent one: with
        some budget left; its ``mixing`` says with how much).
    lp_status : str
        HiGHS's message (the LP), else "".
    levels : int
        Budget levels of the augmented model (VaR/CVaR), else 0.
    """

    error_bound: float = float("inf")
    solves: int = 0
    evaluations: int = 0
    vertices: int = 0
    randomized_states: tuple = ()
    lp_status: str = ""
    levels: int = 0


@dataclass(frozen=True, eq=False)
class ConstrainedSolution(Result):
    r"""The answer of :func:`ssprisk.solve_constrained`.

    Attributes
    ----------
    J : ndarray of shape (n_states,)
        The objective of the returned policy from the start (``J[start]``, = ``value``); NaN
        elsewhere (a constrained optimum depends on where it starts).
    policy : ndarray of shape (n_states, n_actions) or StaticPolicy
        The optimal policy: stationary randomized action probabilities for expectation and
        probability constraints (at most one randomizing state per active constraint), or a
        budget-dependent one with VaR/CVaR (a :class:`~ssprisk.StaticPolicy` acting on the cost
        paid). :func:`ssprisk.simulate`, :func:`ssprisk.outcome_probabilities` and
        :func:`ssprisk.evaluate_static` accept both.
    status : str
        ``"optimal"`` (every constraint holds and the objective is within ``tol`` of the dual
        bound, both certified), ``"optimal_inaccurate"`` (a feasible policy, gap above ``tol``) or
        ``"infeasible"`` (no proper policy meets the bounds: ``constraints[i].least`` says what
        the least achievable value is).
    risk : RiskMeasure
        The objective's measure (:class:`~ssprisk.Expectation`, or :class:`~ssprisk.CVaR` of the
        total cost).
    constraints : tuple of ConstraintValue
        One row per constraint, in the order given, each with its spec and bound as given (a
        ``var:EPS`` row holds the policy's VaR, though the solver bounds :math:`P(C > b)`:
        :func:`~ssprisk.constrained.functionals.solved_as`).
    dual_bound : float
        A certified lower bound on the constrained optimum.
    multipliers : tuple of float
        The Lagrange multipliers, one per constraint.
    outcomes : dict of str to float
        The returned policy's exact outcome probabilities from the start.
    method : str
        ``"lagrangian"``, ``"lp"``, or ``"unconstrained"`` (no constraint is active at the
        risk-neutral optimum).
    """

    J: np.ndarray = field(repr=False)
    policy: object = field(repr=False)
    status: str
    risk: RiskMeasure
    message: str = ""
    stats: ConstrainedStats = field(default_factory=ConstrainedStats, repr=False)
    settings: ConstrainedSettings | None = field(default=None, repr=False)
    wall_time: float = float("nan")
    start: int = 0
    constraints: tuple = ()
    dual_bound: float = float("nan")
    multipliers: tuple = ()
    outcomes: dict = field(default_factory=dict, repr=False)
    method: str = ""
    state_labels: tuple | None = field(default=None, repr=False)
    action_labels: tuple | None = field(default=None, repr=False)

    _not_computed = "a constrained optimum is computed from the start state only"

    def _action_index(self, s: int, *args) -> int:
        pol = self.policy
        if isinstance(pol, np.ndarray) and pol.ndim == 2:
            row = pol[s]
            if np.count_nonzero(row) > 1:
                raise ValueError(f"the policy randomizes at state {s}: its action probabilities are "
                                 f"policy[{s}] = {row.tolist()}")  # fmt: skip
            return int(np.argmax(row))
        return super()._action_index(s, *args)

    def __repr__(self) -> str:
        return (f"ConstrainedSolution(value={float(self.J[self.start]):.10g}, status={self.status!r}, "
                f"dual_bound={self.dual_bound:.10g}, method={self.method!r}, "
                f"constraints={[(c.spec, c.bound, round(c.value, 12)) for c in self.constraints]})")  # fmt: skip


class Candidate:
    """A method's answer before certification (:func:`ssprisk.constrained.certify.finish`): the
    policy (action probabilities, or None when infeasible), the multipliers, the certified dual
    bound, and the work done."""

    def __init__(self, policy, multipliers, dual_bound, method, *, solves=0, evaluations=0, vertices=0,
                 least=None, lp_status="", farkas=None):  # fmt: skip
        self.policy, self.multipliers, self.dual_bound, self.method = policy, tuple(multipliers), dual_bound, method
        self.solves, self.evaluations, self.vertices = solves, evaluations, vertices
        self.least, self.lp_status, self.farkas = least, lp_status, farkas
