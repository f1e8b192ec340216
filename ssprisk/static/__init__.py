"""Static risk of the total cost: VaR and CVaR of the cost to the goal, exact, side by side with nested risk.

Owns :func:`solve_static` (the minimum over history-dependent policies of the risk of the total
cost, by dynamic programs on states augmented with the remaining budget: :mod:`~ssprisk.static.budget`),
:func:`evaluate_static` (the static risk of any policy, nested-risk ones included, from the exact
distribution of its total cost: :mod:`~ssprisk.static.distribution`), and the cost grid the
budget needs (:mod:`~ssprisk.static.grid`). The math is in :mod:`ssprisk.static.solve`. May import
:mod:`ssprisk.api` and everything below it.
"""

from ssprisk.static.distribution import CostDistribution, StaticPolicy
from ssprisk.static.solve import STATIC_MEASURES, StaticSolution, evaluate_static, parse_static, solve_static

__all__ = [
    "solve_static",
    "evaluate_static",
    "StaticSolution",
    "StaticPolicy",
    "CostDistribution",
    "parse_static",
    "STATIC_MEASURES",
]
