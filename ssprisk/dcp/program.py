"""The built program of :func:`ssprisk.dcp.build_dcp` (no cvxpy import: the types are annotations only)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ssprisk.risk import RiskMeasure

__all__ = ["DCProgram", "FORMULATIONS"]

#: The formulations of :func:`ssprisk.dcp.build_dcp`: the sound DCP and the paper's Appendix.
FORMULATIONS = ("exact", "paper")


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

    problem: Any  # cvxpy.Problem
    J: Any  # cvxpy.Variable
    zeta: Any  # cvxpy.Variable or None
    formulation: str
    risk: RiskMeasure
    upper: float
    is_convex: bool
