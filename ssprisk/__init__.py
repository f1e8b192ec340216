"""ssprisk: risk-averse stochastic shortest path planning.

Reproduces and extends Ahmadi, Dixit, Burdick and Ames, "Risk-Averse Stochastic Shortest
Path Planning" (CDC 2021): the transient MDP model, coherent one-step risk measures, exact
risk-averse Bellman solvers, a correct well-posedness certificate, the paper's
difference-convex programs, and the rover experiment of its Table 1.
"""

from .bellman import (
    Solution,
    bellman_operator,
    bellman_residual,
    brute_force,
    evaluate_policy,
    greedy_policy,
    newton,
    policy_iteration,
    policy_operator,
    q_values,
    solve,
    value_iteration,
)
from .errors import ConvergenceWarning, IllPosedError, InvalidSSPError, SolverError
from .mdp import SSP
from .risk import CVaR, EVaR, Expectation, MeanSemideviation, RiskMeasure, WorstCase, coherence_check, parse_risk
from .rover import RoverGrid, paper_grid
from .simulate import MonteCarloResult, exact_failure_probability, simulate
from .wellposed import (
    AssumptionCheck,
    Attractor,
    Prop2Bound,
    RobustCertificate,
    bound_table,
    check_assumption1,
    proposition2_bound,
    robust_attractor,
    robust_certificate,
)

__version__ = "0.1.0"

# cvxpy/dccp and pandas are slow to import: load the DCP and experiment modules on first use.
_LAZY = {
    "solve_dcp": "dcp",
    "build_dcp": "dcp",
    "DCProgram": "dcp",
    "table1": "experiments",
    "sensitivity": "experiments",
    "paper_claims": "experiments",
    "paper_table": "experiments",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'ssprisk' has no attribute {name!r}")


__all__ = [
    "SSP",
    "RiskMeasure",
    "Expectation",
    "CVaR",
    "EVaR",
    "WorstCase",
    "MeanSemideviation",
    "parse_risk",
    "coherence_check",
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
    "check_assumption1",
    "proposition2_bound",
    "robust_certificate",
    "robust_attractor",
    "bound_table",
    "AssumptionCheck",
    "Prop2Bound",
    "RobustCertificate",
    "Attractor",
    "RoverGrid",
    "paper_grid",
    "simulate",
    "exact_failure_probability",
    "MonteCarloResult",
    "solve_dcp",
    "build_dcp",
    "DCProgram",
    "table1",
    "sensitivity",
    "paper_claims",
    "paper_table",
    "InvalidSSPError",
    "IllPosedError",
    "SolverError",
    "ConvergenceWarning",
    "__version__",
]
