"""``solve``: one entry point, a registry of methods, and their settings.

A call reads as in QuantEcon's ``DiscreteDP.solve``: :func:`solve` looks the method up in
:data:`METHODS`, builds its settings (:mod:`ssprisk.solvers.settings`; an unknown option is an error
that lists the valid ones) and calls the solver.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

from ssprisk.dcp import solve_dcp
from ssprisk.model.mdp import SSP
from ssprisk.risk import Expectation, RiskMeasure, parse_risk
from ssprisk.solvers.collapse import solve_collapsed
from ssprisk.solvers.methods import newton, policy_iteration, value_iteration
from ssprisk.solvers.settings import BaseSettings, DCPSettings, NewtonSettings, PISettings, VISettings
from ssprisk.solvers.solution import Solution
from ssprisk.solvers.topological import applies, check_expectation, pipeline, topological, with_first

__all__ = ["Method", "METHODS", "solve"]


class Method(NamedTuple):
    """A registered method: the solver function and its settings class."""

    solver: object
    settings: type[BaseSettings]
    summary: str


#: The methods of :func:`solve`, by name.
METHODS: dict[str, Method] = {
    "auto": Method(newton, NewtonSettings, "topological for the expectation, newton otherwise (default)"),
    "topological": Method(topological, NewtonSettings, "the expectation in topological order, compiled (then newton)"),
    "newton": Method(newton, NewtonSettings, "safeguarded semismooth Newton (default; exact, fastest)"),
    "pi": Method(policy_iteration, PISettings, "policy iteration with exact evaluation (exact, monotone)"),
    "vi": Method(value_iteration, VISettings, "value iteration, Jacobi or Gauss-Seidel"),
    "dcp": Method(solve_dcp, DCPSettings, "the difference-convex program of Proposition 3 (cvxpy + dccp)"),
}


def solve(ssp: SSP, risk: RiskMeasure | str, *, method: str = "auto", **options) -> Solution:
    """Solve the risk-averse SSP :math:`J^* = \\mathfrak D J^*` with the chosen method.

    **Semantics.** :math:`J^*(s)` is the minimum, over the robustly proper policies (those that
    reach the goal with probability 1 under every kernel of the risk envelope), of the nested
    risk of the total cost from :math:`s`; for the expectation, what Storm/PRISM compute as
    ``Rmin=? [F goal]``. States without a robustly proper policy have :math:`J^* = +\\infty`
    (:class:`~ssprisk.IllPosedError`, or status ``"ill_posed"``), and zero-cost improper
    policies never win. Every method returns these values; status ``"optimal"`` means
    *certified*: :math:`|J - J^*| \\le \\mathrm{tol} \\cdot J` by the a-posteriori bound of
    :func:`ssprisk.solvers.certification.certify` (``Solution.stats.error_bound``). Zero-cost
    end components (zero-cost actions that can cycle forever) are collapsed first and the
    quotient solved, which is what makes such models certifiable
    (:mod:`ssprisk.solvers.collapse`; the method functions themselves, such as
    :func:`ssprisk.newton`, solve the model as given). Infinite values at states the start
    cannot reach are listed (``Solution.infinite_states``) and do not make the solve fail.

    Parameters
    ----------
    ssp : SSP
    risk : RiskMeasure or str
        A measure, or a spec such as ``"cvar:0.3"`` (see :func:`ssprisk.parse_risk`).
    method : {"auto", "topological", "newton", "pi", "vi", "dcp"}
        ``"auto"`` (default): ``"topological"`` for the expectation, ``"newton"`` for every
        other measure. ``"topological"``: the compiled risk-neutral pipeline of
        :mod:`ssprisk.solvers.topological` (the components of the model in topological order;
        where it declines, Newton answers and ``Solution.stats.methods`` begins with
        ``"topological"``). Safeguarded semismooth Newton (exact, the fastest for nested risk;
        see benchmarks/RESULTS.md), policy iteration (exact, monotone), value iteration, or
        the difference-convex program of the paper's Proposition 3 (see :data:`METHODS`).
    **options
        The chosen method's settings (the fields of its class in :mod:`ssprisk.solvers.settings`),
        or ``settings=`` an instance of it.

    Returns
    -------
    Solution

    Raises
    ------
    ValueError
        For an unknown method.
    TypeError
        For an option the method does not have (the message lists the valid ones).
    IllPosedError
        When some values are infinite (with ``on_failure="raise"``, the default).
    ConvergenceError
        When the answer cannot be certified to ``tol``, overflows, or the iterations run out
        (with ``on_failure="raise"``); ``.solution`` holds the answer and its bound.

    Examples
    --------
    >>> import numpy as np, ssprisk
    >>> P = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    >>> ssp = ssprisk.SSP.from_dense(P, [[1.0], [0.0]], goal=1, start=0)
    >>> round(ssprisk.solve(ssp, ssprisk.CVaR(0.7)).value_at(), 10)
    3.5
    """
    risk = parse_risk(risk)
    try:
        m = METHODS[method]
    except (KeyError, TypeError):
        raise ValueError(f"unknown method {method!r}; choose one of {sorted(METHODS)}") from None
    settings = options.pop("settings", None)
    try:
        s = m.settings.build(settings, **options)
    except TypeError as exc:
        raise TypeError(f"solve(method={method!r}): {exc}") from None
    solver, ran = m.solver, False
    if method == "topological" or (method == "auto" and isinstance(risk, Expectation)):
        check_expectation(risk, "solve(method='topological')")
        if applies(s):
            sol = pipeline(ssp, risk, s)
            if sol is not None:
                return sol
            ran = True
        solver = newton  # with zero-cost end components collapsed first, as below
    collapsed = solve_collapsed(ssp, risk, solver, s)  # zero-cost end components first
    if not isinstance(collapsed, Solution):
        if collapsed is not None and getattr(s, "certificate", False) is None and s.check_wellposed:
            s = dataclasses.replace(s, certificate=collapsed)  # computed already: not twice
        collapsed = solver(ssp, risk, settings=s)
    return with_first(collapsed, "topological") if ran else collapsed
